"""Compiled (numba) kernel of the block-structured allocation (omni_allocator.allocation).

The same eq. 72-78 as the pure-Python reference ``ControlAllocator._allocate_groups`` (with the
§V-G paper saturation rule, no open-loop hold, no tracking weights: the common call of the rate
loop), written operation for operation like it -- the same order of additions, the same
tie-breaking of min/max, the same safeguarded Newton iteration -- so that both give the same
floats and the same discrete decisions (tests/unit/omni_allocator/test_allocator_kernel.py checks bit-for-bit).
Why: in CPython one allocate() costs ~15 us, nearly all interpreter overhead on 4-element loops.

numba is optional: :func:`load` returns None (and the allocator keeps the reference path) when
numba cannot be imported or ``OMNI_ALLOC_NO_NUMBA=1`` is set.  ``cache=True``: the machine code
is stored in ``__pycache__`` so a fresh process only loads it.

Output layout of ``out`` (float64, size 2 n + 2 k + 4)::

    thrust (n) | speed (n) | bias (k) | offsets (k) | saturated | scale | tau_used | any rotor locked
"""

from __future__ import annotations

import math

import numpy as np

from omni_model.jit import KernelLoader

# The same constants as omni_allocator.allocation (kept equal by a test).
ROOT_STEP_TOL_N = 1e-11
ROOT_MAX_ITER = 60
ROOT_ERR_TOL_N = 1e-10
POWER_REL_TOL = 1e-12

# indices into the constants vector
C_F_MIN, C_F_MAX, C_C_POW, C_C_QUAD, C_TAU, C_EPS, C_SPREAD_OK, C_SPREAD_PAPER, C_POWER, C_MARGIN, C_INV_CF, \
    C_SPARE = range(12)
C_SIZE = 12
# A constants vector of the older size 11 (C_SPARE missing) reads as no_reversal_against_held off.

# status codes of the kernel
OK, GIVE_UP, NOT_FINITE = 0, 1, 2



def _root(a, f_rot, c_pow, c_quad, a_min, a_max, offset, phi_q, weight_sum):  # pragma: no cover (compiled)
    """Eq. 77 root, as allocation._root (``weight_sum`` = m for the unweighted eq. 70)."""
    m = a.shape[0]
    slope_q = c_quad * weight_sum
    if c_pow == 0.0:
        return phi_q
    lo = phi_q if phi_q < -a_max else -a_max
    hi = phi_q if phi_q > -a_min else -a_min
    x = phi_q + offset
    if not (lo <= x and x <= hi):
        x = phi_q
    dx_old = hi - lo
    dx = dx_old
    for _ in range(ROOT_MAX_ITER):
        g = 0.0
        h = 0.0
        kink = False
        for j in range(m):
            y = a[j] + x
            if y > 0.0:
                r = math.sqrt(y)
                g += r
            elif y < 0.0:
                r = math.sqrt(-y)
                g -= r
            else:
                kink = True
                continue
            h += 0.5 / r
        d = c_pow * g + slope_q * (x - phi_q)
        if d == 0.0:
            return x
        if d < 0.0:
            lo = x
        else:
            hi = x
        if hi - lo <= ROOT_STEP_TOL_N:
            return 0.5 * (lo + hi)
        if kink:
            dd = math.inf
            step = 0.0
            newton = lo
        else:
            dd = c_pow * h + slope_q
            step = d / dd
            newton = x - step
        if not (lo < newton and newton < hi) or abs(2.0 * step) > abs(dx_old):
            dx_old = dx
            dx = 0.5 * (hi - lo)
            x = lo + dx
        else:
            dx_old = dx
            dx = step
            x = newton
            if c_pow * h * h * h * step * step <= ROOT_ERR_TOL_N * dd and abs(step) < 1e-3:
                return x
    return x


def _nearest_right(a, x, hi, f_min):  # pragma: no cover (compiled)
    """As allocation._nearest_right; returns (found, phi)."""
    moved = True
    while moved:
        moved = False
        for j in range(a.shape[0]):
            ai = a[j]
            if -f_min - ai < x and x < f_min - ai:
                x = f_min - ai
                moved = True
    return x <= hi, x


def _nearest_left(a, x, lo, f_min):  # pragma: no cover (compiled)
    """As allocation._nearest_left; returns (found, phi)."""
    moved = True
    while moved:
        moved = False
        for j in range(a.shape[0]):
            ai = a[j]
            if -f_min - ai < x and x < f_min - ai:
                x = -f_min - ai
                moved = True
    return x >= lo, x


def _power(a, phi):  # pragma: no cover (compiled)
    total = 0.0
    for j in range(a.shape[0]):
        y = abs(a[j] + phi)
        total += y * math.sqrt(y)
    return total


def _power_cost(a, f_rot, phi, eps, weighted, w):  # pragma: no cover (compiled)
    power = 0.0
    track = 0.0
    if weighted:
        for j in range(a.shape[0]):
            y = a[j] + phi
            ya = abs(y)
            power += ya * math.sqrt(ya)
            track += w[j] * (y - f_rot[j]) * (y - f_rot[j])
        return power, (1.0 - eps) * power + eps * track
    for j in range(a.shape[0]):
        y = a[j] + phi
        ya = abs(y)
        power += ya * math.sqrt(ya)
        track += (y - f_rot[j]) * (y - f_rot[j])
    return power, (1.0 - eps) * power + eps * track


def _solve_group(a, fr, active, held, n_held, lsign, lrev, phi_t, lo, hi, base_lo, base_hi, t, f_min, tau, eps,
                 power_on, margin, last, weighted, w):  # pragma: no cover (compiled)
    """As ControlAllocator._solve_group (eq. 70 weighted by ``w`` if ``weighted``); ``active`` (the locks) is updated in place,
    ``held`` marks the locks of open-loop rotors (never released), ``n_held`` counts them.

    Returns (found, phi, tau_used)."""
    m = a.shape[0]
    tau_used = tau
    while True:
        ok_r, right = _nearest_right(a, phi_t if phi_t > lo else lo, hi, f_min)
        ok_l, left = _nearest_left(a, phi_t if phi_t < hi else hi, lo, f_min)
        if ok_r or ok_l:
            break
        any_lock = False
        for j in range(m):
            if active[j]:
                any_lock = True
        if not any_lock:
            return False, 0.0, tau_used
        # max(t - reversal) over the releasable locks, first maximal kept (Python's max)
        first = True
        age_max = 0.0
        for j in range(m):
            if active[j] and not (n_held > 0 and held[j]):
                age = t - lrev[j]
                if first or age > age_max:
                    age_max = age
                    first = False
        if first:
            return False, 0.0, tau_used     # only open-loop locks left: no bias
        tau_used = age_max
        for j in range(m):
            if active[j] and not (n_held > 0 and held[j]) and not (t - lrev[j] < tau_used):
                active[j] = False
        lo = base_lo
        hi = base_hi
        for j in range(m):
            if active[j]:
                if lsign[j] > 0.0:
                    v = f_min - a[j]
                    if v > lo:
                        lo = v
                else:
                    v = -f_min - a[j]
                    if v < hi:
                        hi = v
        if lo <= phi_t and phi_t <= hi:
            inside = True
            for j in range(m):
                y = a[j] + phi_t
                if -f_min < y and y < f_min:
                    inside = False
                    break
            if inside:
                return True, phi_t, tau_used
    if not ok_l:
        return True, right, tau_used
    if not ok_r:
        return True, left, tau_used
    if margin > 0.0:
        n_left = 0
        n_right = 0
        for j in range(m):
            if last[j] != 0.0 and (a[j] + left) * last[j] < 0.0:
                n_left += 1
            if last[j] != 0.0 and (a[j] + right) * last[j] < 0.0:
                n_right += 1
        if (n_left > 0) != (n_right > 0):
            if n_left > 0:
                jump = left
                stay = right
            else:
                jump = right
                stay = left
            side = 0.0
            for j in range(m):
                if last[j] != 0.0 and (a[j] + jump) * last[j] < 0.0:
                    side = last[j]
                    break
            for j in range(m):
                reversing = last[j] != 0.0 and (a[j] + jump) * last[j] < 0.0
                if not reversing and last[j] == side and abs(a[j] + jump) < f_min + margin:
                    return True, stay, tau_used
    p_left, j_left = _power_cost(a, fr, left, eps, weighted, w)
    p_right, j_right = _power_cost(a, fr, right, eps, weighted, w)
    if power_on:
        limit = _power(a, phi_t) * (1.0 + POWER_REL_TOL) + 1e-15
        left_ok = p_left <= limit
        right_ok = p_right <= limit
        if left_ok != right_ok:
            return True, (left if left_ok else right), tau_used
    return True, (left if j_left <= j_right else right), tau_used


def _keep_directions(a, last, phi, phi_t, base_lo, base_hi, f_min):  # pragma: no cover (compiled)
    """As omni_allocator.allocation._keep_directions."""
    m = a.shape[0]
    count = 0
    for j in range(m):
        if last[j] != 0.0 and (a[j] + phi) * last[j] < 0.0:
            count += 1
    if count < 2:
        return phi
    lo = base_lo
    hi = base_hi
    for j in range(m):
        if last[j] > 0.0:
            v = f_min - a[j]
            if v > lo:
                lo = v
        elif last[j] < 0.0:
            v = -f_min - a[j]
            if v < hi:
                hi = v
    if lo > hi:
        return phi
    return min(max(phi_t, lo), hi)


def _spare_held(a, last, held_sign, phi, phi_t, lo, hi, f_min, f_rot, eps, weighted, w):  # pragma: no cover
    """As omni_allocator.allocation._spare_held (compiled)."""
    m = a.shape[0]
    c_lo = lo
    c_hi = hi
    constrained = False
    for j in range(m):
        s = last[j]
        x = a[j]
        if s != 0.0 and (x + phi) * s < 0.0:
            against = False
            for i in range(m):
                if i != j and held_sign[i] == s:
                    against = True
                    break
            if not against:
                continue
            constrained = True
            if s > 0.0:
                if f_min - x > c_lo:
                    c_lo = f_min - x
            elif -f_min - x < c_hi:
                c_hi = -f_min - x
    if not constrained or c_lo > c_hi:
        return phi
    ok_r, right = _nearest_right(a, phi_t if phi_t > c_lo else c_lo, c_hi, f_min)
    ok_l, left = _nearest_left(a, phi_t if phi_t < c_hi else c_hi, c_lo, f_min)
    if not ok_l:
        return right if ok_r else phi
    if not ok_r:
        return left
    _, j_left = _power_cost(a, f_rot, left, eps, weighted, w)
    _, j_right = _power_cost(a, f_rot, right, eps, weighted, w)
    return left if j_left <= j_right else right


def _spare_group(values, frg, last, lock_sign_g, active, group, hard, phi, phi_t, lo, hi, f_min, eps, weighted, w,
                 held_sign):  # pragma: no cover (compiled)
    """As ControlAllocator._spare_held_rotors: the held locks' signs into ``held_sign``, then _spare_held."""
    m = values.shape[0]
    any_held = False
    for j in range(m):
        held_sign[j] = 0.0
        if active[j] and hard[group[j]]:
            held_sign[j] = lock_sign_g[j]
            any_held = True
    if not any_held:
        return phi
    return _spare_held(values, last, held_sign, phi, phi_t, lo, hi, f_min, frg, eps, weighted, w)


def _phi_nonempty(a, f_min, f_max):  # pragma: no cover (compiled)
    a_min = a[0]
    a_max = a[0]
    for j in range(1, a.shape[0]):
        if a[j] < a_min:
            a_min = a[j]
        if a[j] > a_max:
            a_max = a[j]
    lo = -f_max - a_min
    hi = f_max - a_max
    if lo > hi:
        return False
    ok, _ = _nearest_right(a, lo, hi, f_min)
    return ok


def allocate_groups(a_all, f_all, groups, lock_sign, lock_rev, offsets, last_sign, hard, use_hard, weights,
                    use_weights, t, c, out, locked):  # pragma: no cover
    """Eq. 72-78 over the rotor groups (``groups`` (k, m) rotor indices); results into ``out``/``locked``.

    ``hard`` (n,) bools, used if ``use_hard``: the open-loop rotors whose locks are never released.
    ``weights`` (n,), used if ``use_weights``: the eq. 70 tracking weights (a group whose weights are all 1
    takes the unweighted path, as the reference).
    ``c``: the constants, see ``C_*``.  Returns OK; NOT_FINITE if an entry of ``a_all`` or ``f_all`` is not
    finite (nothing done: the reference names the argument); GIVE_UP when the open-loop rotors leave some
    group without a bias (``out`` is then incomplete: the caller runs the reference, which scales the
    command, from the unchanged state).
    """
    f_min = c[C_F_MIN]
    f_max = c[C_F_MAX]
    c_pow = c[C_C_POW]
    c_quad = c[C_C_QUAD]
    tau = c[C_TAU]
    eps = c[C_EPS]
    spread_ok = c[C_SPREAD_OK]
    spread_paper = c[C_SPREAD_PAPER]
    power_on = c[C_POWER] != 0.0
    margin = c[C_MARGIN]
    inv_cf = c[C_INV_CF]
    spare = use_hard and c.shape[0] > C_SPARE and c[C_SPARE] != 0.0
    k = groups.shape[0]
    m = groups.shape[1]
    n = a_all.shape[0]
    for i in range(n):
        if not (math.isfinite(a_all[i]) and math.isfinite(f_all[i])):
            return NOT_FINITE
    ga = np.empty((k, m))
    gf = np.empty((k, m))
    g_min = np.empty(k)
    g_max = np.empty(k)
    for g in range(k):
        for j in range(m):
            ga[g, j] = a_all[groups[g, j]]
            gf[g, j] = f_all[groups[g, j]]
        lo_v = ga[g, 0]
        hi_v = ga[g, 0]
        for j in range(1, m):
            if ga[g, j] < lo_v:
                lo_v = ga[g, j]
            if ga[g, j] > hi_v:
                hi_v = ga[g, j]
        g_min[g] = lo_v
        g_max[g] = hi_v
    scale = 1.0
    saturated = False
    for g in range(k):
        if g_max[g] - g_min[g] > spread_ok and not _phi_nonempty(ga[g], f_min, f_max):
            saturated = True
            break
    if saturated:
        # §V-G paper rule: spread <= 2 f_max - 4 f_min
        largest = 0.0
        for g in range(k):
            s = g_max[g] - g_min[g]
            if g == 0 or s > largest:
                largest = s
        scale = spread_paper / largest
        if not (scale < 1.0):
            scale = 1.0
        for g in range(k):
            for j in range(m):
                ga[g, j] = scale * ga[g, j]
            g_min[g] = scale * g_min[g]
            g_max[g] = scale * g_max[g]
    tau_used = tau
    any_locked = False
    for i in range(n):
        locked[i] = False
    active = np.empty(m, dtype=np.bool_)
    held = np.zeros(m, dtype=np.bool_)
    last = np.empty(m)
    wg = np.empty(m)
    held_sign = np.zeros(m)
    for g in range(k):
        values = ga[g]
        frg = gf[g]
        a_min = g_min[g]
        a_max = g_max[g]
        weighted = False
        if use_weights:
            for j in range(m):
                wg[j] = weights[groups[g, j]]
                if wg[j] != 1.0:
                    weighted = True
        if not weighted:
            s_f = 0.0
            s_a = 0.0
            for j in range(m):
                s_f += frg[j]
                s_a += values[j]
            phi_q = (s_f - s_a) / m
            phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, offsets[g], phi_q, float(m))
        else:
            # Weighted eq. 70: the quadratic part's minimiser and slope use the weights.
            w_sum = 0.0
            for j in range(m):
                w_sum += wg[j]
            s_w = 0.0
            for j in range(m):
                s_w += wg[j] * (frg[j] - values[j])
            phi_q = s_w / w_sum
            phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, 0.0, phi_q, w_sum)
        out[2 * n + k + g] = phi_t - phi_q
        base_lo = -f_max - a_min
        base_hi = f_max - a_max
        lo = base_lo
        hi = base_hi
        n_locks = 0
        for j in range(m):
            active[j] = lock_sign[g, j] != 0.0
            last[j] = last_sign[groups[g, j]]
            if active[j]:
                n_locks += 1
                x = values[j]
                if lock_sign[g, j] > 0.0:
                    if f_min - x > lo:
                        lo = f_min - x
                elif -f_min - x < hi:
                    hi = -f_min - x
        feasible = lo <= phi_t and phi_t <= hi
        if feasible and f_min > 0.0:
            for j in range(m):
                y = values[j] + phi_t
                if -f_min < y and y < f_min:
                    feasible = False
                    break
        if feasible:
            phi = phi_t
            found = True
            if margin > 0.0:
                phi = _keep_directions(values, last, phi_t, phi_t, base_lo, base_hi, f_min)
            if spare and n_locks > 0:
                phi = _spare_group(values, frg, last, lock_sign[g], active, groups[g], hard, phi, phi_t, lo, hi,
                                   f_min, eps, weighted, wg, held_sign)
        else:
            n_held = 0
            for j in range(m):
                held[j] = use_hard and active[j] and hard[groups[g, j]]
                if held[j]:
                    n_held += 1
            found, phi, used = _solve_group(values, frg, active, held, n_held, lock_sign[g], lock_rev[g], phi_t, lo,
                                            hi, base_lo, base_hi, t, f_min, tau, eps, power_on, margin, last,
                                            weighted, wg)
            if used < tau_used:
                tau_used = used
            if not found and n_held > 0:
                return GIVE_UP
            if found and margin > 0.0:
                phi = _keep_directions(values, last, phi, phi_t, base_lo, base_hi, f_min)
            if found and spare and n_held > 0:
                h_lo = base_lo
                h_hi = base_hi
                for j in range(m):
                    if active[j]:
                        x = values[j]
                        if lock_sign[g, j] > 0.0:
                            if f_min - x > h_lo:
                                h_lo = f_min - x
                        elif -f_min - x < h_hi:
                            h_hi = -f_min - x
                phi = _spare_group(values, frg, last, lock_sign[g], active, groups[g], hard, phi, phi_t, h_lo, h_hi,
                                   f_min, eps, weighted, wg, held_sign)
        for j in range(m):
            if active[j]:
                locked[groups[g, j]] = True
                any_locked = True
        if not found:
            phi = phi_t
            saturated = True
            for j in range(m):
                x = values[j] + phi
                sign = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 1.0)
                mag = abs(x)
                if mag < f_min:
                    mag = f_min
                if f_max < mag:
                    mag = f_max
                out[groups[g, j]] = sign * mag
        else:
            for j in range(m):
                out[groups[g, j]] = values[j] + phi
        out[2 * n + g] = phi
    for i in range(n):
        f = out[i]
        out[n + i] = math.copysign(math.sqrt(abs(f) * inv_cf), f)   # eq. 79
    out[2 * n + 2 * k] = 1.0 if saturated else 0.0
    out[2 * n + 2 * k + 1] = scale
    out[2 * n + 2 * k + 2] = tau_used
    out[2 * n + 2 * k + 3] = 1.0 if any_locked else 0.0
    return OK


# indices into the rate prelude's constants vector
R_JX, R_JY, R_JZ, R_K, R_MOMENTUM, R_LIMIT, R_HOLD, R_REDISTRIBUTION, R_LEAD_K, R_LEAD = range(10)
R_SIZE = 10


def rate_prelude(omega_cmd, omega, speeds, last_speed_cmd, last_thrust, rc, momentum, spin, torque,
                 flags):  # pragma: no cover (compiled)
    """The cascaded rate loop's tick before the allocator (omni_allocator.rate.OnboardRateLoop.step).

    Eq. 68 (as AngularVelocityController.torque_tuple, with the rotor momentum ``momentum`` (3, n)
    = J_rot h_i n_i), the uncontrolled/open-loop flags (as OnboardRateLoop._uncontrolled) and the
    rotor-momentum lead with ``spin`` (3, n); constants ``rc`` see ``R_*`` (R_LEAD_K = 1/T).  Into
    ``torque`` (3) and ``flags`` (2 n: uncontrolled, then open-loop band); returns False (outputs
    incomplete) when the torque is not finite.
    """
    n = speeds.shape[0]
    k = rc[R_K]
    use_momentum = rc[R_MOMENTUM] != 0.0
    limit = rc[R_LIMIT]
    hold = rc[R_HOLD]
    redistribution = rc[R_REDISTRIBUTION] != 0.0
    lead_k = rc[R_LEAD_K]
    use_lead = rc[R_LEAD] != 0.0
    cx = omega_cmd[0]
    cy = omega_cmd[1]
    cz = omega_cmd[2]
    wx = omega[0]
    wy = omega[1]
    wz = omega[2]
    jxx = rc[R_JX]
    jyy = rc[R_JY]
    jzz = rc[R_JZ]
    lx = jxx * wx
    ly = jyy * wy
    lz = jzz * wz
    if use_momentum:
        hx = 0.0
        hy = 0.0
        hz = 0.0
        for i in range(n):
            w = speeds[i]
            hx += momentum[0, i] * w
            hy += momentum[1, i] * w
            hz += momentum[2, i] * w
        lx += hx
        ly += hy
        lz += hz
    tx = k * jxx * (cx - wx) + (wy * lz - wz * ly)
    ty = k * jyy * (cy - wy) + (wz * lx - wx * lz)
    tz = k * jzz * (cz - wz) + (wx * ly - wy * lx)
    if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
        return False
    for i in range(n):
        w = speeds[i]
        flags[n + i] = -hold < w and w < hold
        if redistribution:
            flags[i] = (-limit < w and w < limit) or w * last_thrust[i] < 0.0
        else:
            flags[i] = False
    if use_lead:
        for i in range(n):
            if not flags[i]:
                d = (last_speed_cmd[i] - speeds[i]) * lead_k
                tx += spin[0, i] * d
                ty += spin[1, i] * d
                tz += spin[2, i] * d
    torque[0] = tx
    torque[1] = ty
    torque[2] = tz
    return True


_JITTED = ("_root", "_nearest_right", "_nearest_left", "_power", "_power_cost", "_solve_group", "_keep_directions", "_spare_held",
           "_spare_group", "_phi_nonempty", "allocate_groups", "rate_prelude")


def warm_up() -> None:
    """Run the kernel once on a dummy problem (compiles or loads the cache)."""
    n = 8
    groups = np.array([[0, 1, 2, 3], [4, 5, 6, 7]], dtype=np.int64)
    out = np.empty(2 * n + 2 * 2 + 4)
    locked = np.empty(n, dtype=np.bool_)
    globals()["allocate_groups"](np.ones(n), np.ones(n), groups, np.zeros((2, 4)), np.zeros((2, 4)), np.zeros(2),
                                 np.ones(n), np.zeros(n, dtype=np.bool_), False, np.ones(n), False, 0.0,
                                 np.array([0.1, 10.0, 0.075, 1.9, 0.75, 0.95, 9.9, 19.6, 1.0, 0.0, 1.0, 0.0]), out, locked)
    ones = np.ones(n)
    globals()["rate_prelude"](np.zeros(3), np.zeros(3), ones, ones, ones, np.ones(R_SIZE), np.ones((3, n)),
                              np.ones((3, n)), np.empty(3), np.empty(2 * n, dtype=np.bool_))


def load_rate_prelude():
    """The compiled :func:`rate_prelude`, or None (as :func:`load`)."""
    return None if load() is None else globals()["rate_prelude"]


def _load_tick() -> None:
    """The rate loop's whole compiled tick (omni_allocator._tick) calls these kernels: loaded with them, so
    that warming the allocator kernel (make install) warms it too.  Its failure leaves this kernel usable."""
    try:
        from omni_allocator import _tick

        _tick.load()
    except Exception:
        pass


# The compiled allocate_groups, or None if numba is unavailable or OMNI_ALLOC_NO_NUMBA=1 (LOADER.error).
LOADER = KernelLoader(globals(), _JITTED, "allocate_groups", "OMNI_ALLOC_NO_NUMBA", "allocator", warm_up,
                      after=_load_tick)
load = LOADER.load
