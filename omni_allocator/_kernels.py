"""Eq. 72-78 of the block-structured allocation with the §V-G saturation: the one source of
omni_allocator.allocation.ControlAllocator and of the rate loop's compiled tick (omni_allocator._tick).

:func:`allocate_groups` solves every rotor group (eq. 76: phi~* by eq. 77, then Phi_hyst, eq. 78); the
allocator keeps the state (directions of rotation, reversal times, warm starts) and calls it, or calls
the group pieces (:func:`_root`, :func:`_solve_group`, :func:`_phi_nonempty`) for a failed rotor.
:func:`load` compiles them with numba (``cache=True``: the machine code is stored in ``__pycache__``
so a fresh process only loads it); when numba cannot be imported or ``OMNI_ALLOC_NO_NUMBA=1`` is set it
returns None and the module keeps these very functions, which the allocator then runs uncompiled.  Why
compiled: the work is 4-element loops, nearly all interpreter overhead in CPython.
tests/unit/omni_allocator/test_allocator_kernel.py runs them both ways, bit for bit, and against the
frozen former pure-Python allocator (tests/oracles/allocator_reference.py).

Output layout of ``out`` (float64, size 2 n + 2 k + 4)::

    thrust (n) | speed (n) | bias (k) | offsets (k) | saturated | scale | tau_used | any rotor locked
"""

from __future__ import annotations

import math

import numpy as np

from omni_model.jit import KernelLoader

# Newton/bisection stops when the step is below this (N); the remaining error
# is then far below it because the iteration converges quadratically.
ROOT_STEP_TOL_N = 1e-11
ROOT_MAX_ITER = 60
# Newton also stops when its predicted remaining error is below this (N).  A bias error of 1e-10 N
# changes the cost by ~1e-20 (J is quadratic at its minimum), far below any tolerance of interest.
ROOT_ERR_TOL_N = 1e-10
# Relative slack on the eq. 78 comparison so that a candidate whose power
# equals the reference up to rounding counts as satisfying it.
POWER_REL_TOL = 1e-12

# indices into the constants vector (C_BOUNDARY: 1.0 for the 'boundary' saturation rule, 0.0 for the paper's)
C_F_MIN, C_F_MAX, C_C_POW, C_C_QUAD, C_TAU, C_EPS, C_SPREAD_OK, C_SPREAD_PAPER, C_POWER, C_MARGIN, C_INV_CF, \
    C_SPARE, C_BOUNDARY = range(13)
C_SIZE = 13

# status codes of the kernel
OK, GIVE_UP, NOT_FINITE = 0, 1, 2


def _root(a, f_rot, c_pow, c_quad, a_min, a_max, offset, phi_q, weight_sum):
    """Root of eq. 77 (with the sign): the unconstrained minimiser phi~* of eq. 76.

    J'(phi) = c_pow sum sgn(y_i) |y_i|^1/2 + c_quad sum w_i (y_i - f_rot,i), y_i = a_i + phi, is strictly
    increasing (``weight_sum`` = sum w_i, m for the unweighted eq. 70).  Safeguarded Newton (Numerical
    Recipes' rtsafe): a Newton step is taken when it stays inside the bracket and shrinks the step fast
    enough, else the bracket is bisected.  Newton stops when the predicted error after the step,
    |J'''| step^2 / (2 J''), is below ROOT_ERR_TOL_N.  ``phi_q`` is the minimiser of the quadratic part
    alone, ``a_min``/``a_max`` the extremes of ``a``; the iteration starts at phi_q + ``offset``: the
    caller passes the previous call's phi~* - phi_q, which is nearly unchanged between 2 ms steps.
    """
    m = a.shape[0]
    slope_q = c_quad * weight_sum
    if c_pow == 0.0:
        return phi_q
    # Bracket: below min(phi_q, -max a) both parts of J' are <= 0, above max(phi_q, -min a) both >= 0.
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
            newton = lo   # infinite curvature: force a bisection
        else:
            dd = c_pow * h + slope_q
            step = d / dd
            newton = x - step
        # Bisect when Newton leaves the bracket, stalls at a kink or does not halve the step
        # (near the sqrt kinks plain Newton can oscillate).
        if not (lo < newton and newton < hi) or abs(2.0 * step) > abs(dx_old):
            dx_old = dx
            dx = 0.5 * (hi - lo)
            x = lo + dx
        else:
            dx_old = dx
            dx = step
            x = newton
            # Newton's error after this step is about |J'''| step^2 / (2 J''); |J'''| <= 2 c_pow sum u^3
            # <= 2 c_pow h^3 with u = 1/(2|y|^1/2) >= 0, a bound that needs no extra sum.
            if c_pow * h * h * h * step * step <= ROOT_ERR_TOL_N * dd and abs(step) < 1e-3:
                return x
    return x


def _nearest(a, x, bound, f_min, right):
    """The feasible bias nearest ``x`` outside every hole (-f_min - a_i, f_min - a_i): with ``right`` the
    smallest phi >= x, at most ``bound``, else the largest phi <= x, at least ``bound``: (found, phi)."""
    moved = True
    while moved:
        moved = False
        for j in range(a.shape[0]):
            ai = a[j]
            if -f_min - ai < x and x < f_min - ai:
                x = f_min - ai if right else -f_min - ai
                moved = True
    return (x <= bound) if right else (x >= bound), x


def _power(a, phi):
    """Eq. 69 for one group: sum |a_i + phi|^(3/2)."""
    total = 0.0
    for j in range(a.shape[0]):
        y = abs(a[j] + phi)
        total += y * math.sqrt(y)
    return total


def _power_cost(a, f_rot, phi, eps, weighted, w):
    """Eq. 69 and eq. 76 (eq. 70 weighted by ``w`` if ``weighted``) for one group at bias phi, in one pass."""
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
                 power_on, margin, last, weighted, w):
    """Eq. 76-78 for one group when phi~* is not in Phi_hyst: (found, phi*, tau_hyst used).

    ``lo``/``hi`` bound phi by f_max and the hysteresis locks (``active``, with sign ``lsign`` and reversal
    time ``lrev``; updated in place to the locks kept), ``base_lo``/``base_hi`` by f_max only.  ``held``
    marks the locks of open-loop rotors, never released (``n_held`` counts them).  The optimum of the convex
    J over Phi_hyst (a union of intervals) is one of the two feasible points next to phi~*.  When Phi_hyst
    is empty, tau_hyst is shrunk to the age of the oldest releasable lock, which releases it (and any as
    old), as lowering tau_hyst toward 0 does (§V-E).  ``found`` is False if even Phi (no hysteresis) is
    empty.  ``margin``/``last``: AllocatorParams.reversal_drag_margin_N and the directions of rotation;
    eq. 70 weighted by ``w`` if ``weighted``.
    """
    m = a.shape[0]
    tau_used = tau
    while True:
        ok_r, right = _nearest(a, phi_t if phi_t > lo else lo, hi, f_min, True)
        ok_l, left = _nearest(a, phi_t if phi_t < hi else hi, lo, f_min, False)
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
        # A jump that reverses a rotor while leaving another rotor of the group just outside its hole on
        # the side being left drags that one over a tick later: two rotors of one group in the open-loop
        # band at once, which leaves the group's bias no freedom to carry their thrust (§VII).  Prefer
        # the candidate that reverses nothing then (it is feasible, only eq. 78 / the cost prefer the jump).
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
        # Eq. 78: only biases needing no more power than the unconstrained optimum, if any.
        limit = _power(a, phi_t) * (1.0 + POWER_REL_TOL) + 1e-15
        left_ok = p_left <= limit
        right_ok = p_right <= limit
        if left_ok != right_ok:
            return True, (left if left_ok else right), tau_used
    return True, (left if j_left <= j_right else right), tau_used


def _keep_directions(a, last, phi, phi_t, base_lo, base_hi, f_min):
    """The group's bias ``phi``, unless it reverses two of the group's rotors at once (relative to their
    directions ``last``): then the bias nearest phi~* that keeps every direction, if one exists (with the
    drag margin on, see AllocatorParams.reversal_drag_margin_N).

    Two rotors of one group in the open-loop band together leave the group's bias no freedom to carry
    their thrust (§VII).  The drag margin stops a jump that drags a second rotor over a tick later; this
    stops the jump (or the move of phi~* itself) that takes both over in the same tick.  The nearest-
    candidate choice of eq. 76-78 cannot see the bias that keeps them: it lies beyond their holes.
    Nothing is kept when no bias keeps every direction.
    """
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


def _spare_held(a, last, held_sign, phi, phi_t, lo, hi, f_min, f_rot, eps, weighted, w):
    """The group's bias ``phi``, unless it reverses a rotor (relative to its direction ``last``) away from the
    direction ``held_sign`` of a held rotor of the group (the lock of a rotor in the open-loop band, never
    released): then the feasible bias in [lo, hi] nearest phi~* on either side (the cheaper by eq. 76) that
    keeps the direction of every such rotor, if one exists (AllocatorParams.no_reversal_against_held).

    Why: after such a reversal the group holds two opposite locks, a_i + phi >= f_min and a_j + phi <= -f_min
    (eq. 74-75 with the hysteresis): Phi_hyst is empty as soon as a_i - a_j < 2 f_min, and since the held lock
    is never released the command's torque is scaled down until one of the locks expires -- up to tau_hyst
    with little torque, the attitude error grows, and the expiry releases the bias in one large jump that
    reverses fast rotors (seed 7 of hover-attitudes, §VII).  Locks of one sign only bound phi on one side and
    never conflict.  Eq. 70 weighted by ``w`` if ``weighted``.
    """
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
    ok_r, right = _nearest(a, phi_t if phi_t > c_lo else c_lo, c_hi, f_min, True)
    ok_l, left = _nearest(a, phi_t if phi_t < c_hi else c_hi, c_lo, f_min, False)
    if not ok_l:
        return right if ok_r else phi
    if not ok_r:
        return left
    _, j_left = _power_cost(a, f_rot, left, eps, weighted, w)
    _, j_right = _power_cost(a, f_rot, right, eps, weighted, w)
    return left if j_left <= j_right else right


def _spare_group(values, frg, last, lock_sign_g, active, group, hard, phi, phi_t, lo, hi, f_min, eps, weighted, w,
                 held_sign):
    """The group's bias after :func:`_spare_held` with the signs of its held locks (those of rotors in
    ``hard``, written into the scratch ``held_sign``); ``lo``/``hi``: the bounds of eq. 74-75 and of the
    locks kept."""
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


def _phi_nonempty(a, f_min, f_max):
    """Eq. 74-75: is there a bias phi with f_min <= |a_i + phi| <= f_max for every rotor of the group?"""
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
    ok, _ = _nearest(a, lo, hi, f_min, True)
    return ok


def _clip_magnitude(x, f_min, f_max, sign_hint):
    """Clip |x| into [f_min, f_max]; a zero thrust takes the direction ``sign_hint`` (+ when that is 0)."""
    if x > 0.0:
        sign = 1.0
    elif x < 0.0:
        sign = -1.0
    elif sign_hint != 0.0:
        sign = sign_hint
    else:
        sign = 1.0
    mag = abs(x)
    if mag < f_min:
        mag = f_min
    if f_max < mag:
        mag = f_max
    return sign * mag


def _pattern_scale_intervals(a, f_min, f_max, s_lo_out, s_hi_out):
    """Scales s > 0 for which s*a has a feasible bias (eq. 74-75), as intervals, one per sign pattern, into
    ``s_lo_out``/``s_hi_out`` (at least m + 1 entries); returns how many.

    With a sorted ascending (b_1..b_m), the only sign patterns worth trying put the k smallest rotors
    negative.  Pattern k is feasible iff the negatives and the positives each spread by at most
    f_max - f_min, the whole group by at most 2 f_max (both present), and the gap between the largest
    negative and the smallest positive is at least 2 f_min: linear conditions in s.
    """
    b = np.sort(a)
    m = b.shape[0]
    count = 0
    for k in range(m + 1):
        s_lo = 0.0
        s_hi = math.inf
        if k >= 1 and b[k - 1] > b[0]:
            v = (f_max - f_min) / (b[k - 1] - b[0])
            if v < s_hi:
                s_hi = v
        if k < m and b[m - 1] > b[k]:
            v = (f_max - f_min) / (b[m - 1] - b[k])
            if v < s_hi:
                s_hi = v
        if 0 < k and k < m:
            if b[m - 1] > b[0]:
                v = 2.0 * f_max / (b[m - 1] - b[0])
                if v < s_hi:
                    s_hi = v
            gap = b[k] - b[k - 1]
            if gap <= 0.0:
                if f_min > 0.0:
                    continue
            else:
                v = 2.0 * f_min / gap
                if v > s_lo:
                    s_lo = v
        if s_lo <= s_hi:
            s_lo_out[count] = s_lo
            s_hi_out[count] = s_hi
            count += 1
    return count


def _boundary_scale(ga, groups, f_min, f_max):
    """§V-G 'boundary' rule: the largest s in (0, 1] such that s*v is attainable (every group of ``ga``, the
    entries of row g that ``groups`` fills, has a feasible bias); 0 if none.  The candidates are the upper ends
    of the groups' pattern intervals, tried from the largest down."""
    k = ga.shape[0]
    width = ga.shape[1] + 1
    s_lo = np.empty((k, width))
    s_hi = np.empty((k, width))
    counts = np.empty(k, dtype=np.int64)
    candidates = np.empty(k * width)
    n_cand = 0
    for g in range(k):
        counts[g] = _pattern_scale_intervals(ga[g, :_group_size(groups, g)], f_min, f_max, s_lo[g], s_hi[g])
        for j in range(counts[g]):
            candidates[n_cand] = s_hi[g, j] if s_hi[g, j] < 1.0 else 1.0
            n_cand += 1
    candidates = np.sort(candidates[:n_cand])
    scaled = np.empty(ga.shape[1])
    for index in range(n_cand - 1, -1, -1):
        s = candidates[index]
        if s <= 0.0:
            continue
        every = True
        for g in range(k):
            some = False
            for j in range(counts[g]):
                if s_lo[g, j] <= s and s <= s_hi[g, j]:
                    some = True
                    break
            if not some:
                every = False
                break
        if every:
            # Step inside by a hair so rounding does not put the bias set on the wrong side of empty.
            inside = s * (1.0 - 1e-12)
            for g in range(k):
                m = _group_size(groups, g)
                for j in range(m):
                    scaled[j] = inside * ga[g, j]
                if not _phi_nonempty(scaled[:m], f_min, f_max):
                    return s
            return inside
    return 0.0


def _group_size(groups, g):
    """Rotors in group ``g``: its row of ``groups`` up to the first padding entry (-1)."""
    m = groups.shape[1]
    while m > 0 and groups[g, m - 1] < 0:
        m -= 1
    return m


def allocate_groups(a_all, f_all, groups, lock_sign, lock_rev, offsets, last_sign, hard, use_hard, weights,
                    use_weights, t, c, out, locked, clip_held=False):
    """Eq. 72-78 over the rotor groups, with the §V-G saturation; results into ``out``/``locked``.

    ``a_all`` (n,) N: B^+ v (eq. 73, efficacy-compensated); ``f_all`` (n,) N: the current thrusts.
    ``groups`` (k, m) rotor indices, a shorter group padded with -1 at the end of its row; ``lock_sign``,
    ``lock_rev`` (k, m): per group position the hysteresis lock (required sign, 0: none; reversal time, s).
    ``offsets`` (k,): the warm starts phi~* - phi_q of the eq. 77 root (the new ones go to ``out``).
    ``last_sign`` (n,): the directions of rotation, read for the drag margin, no_reversal_against_held and
    ``clip_held`` (zeros otherwise).
    ``hard`` (n,) bools, used if ``use_hard``: the open-loop rotors whose locks are never released.
    ``weights`` (n,), used if ``use_weights``: the eq. 70 tracking weights (a group whose weights are all 1
    takes the unweighted path).
    ``c``: the constants, see ``C_*``.  Returns OK; NOT_FINITE if an entry of ``a_all`` or ``f_all`` is not
    finite (nothing done: the caller names the argument); GIVE_UP when the open-loop rotors leave some
    group without a bias (``out`` is then incomplete but for the warm starts of the groups solved so far:
    the caller scales the command and calls again).  With ``clip_held`` such a group keeps every rotor's
    direction instead (the locked ones' signs, the others' last), its bias in the middle of the binding
    bounds and the magnitudes clipped into [f_min, f_max] (a wrench error, reported as saturated).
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
    spare = use_hard and c[C_SPARE] != 0.0
    boundary = c[C_BOUNDARY] != 0.0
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
        mg = _group_size(groups, g)
        for j in range(mg):
            ga[g, j] = a_all[groups[g, j]]
            gf[g, j] = f_all[groups[g, j]]
        lo_v = ga[g, 0]
        hi_v = ga[g, 0]
        for j in range(1, mg):
            if ga[g, j] < lo_v:
                lo_v = ga[g, j]
            if ga[g, j] > hi_v:
                hi_v = ga[g, j]
        g_min[g] = lo_v
        g_max[g] = hi_v
    scale = 1.0
    saturated = False
    # §V-G: is the command attainable?  Cheap spread test first, exact check only if needed.
    for g in range(k):
        if g_max[g] - g_min[g] > spread_ok and not _phi_nonempty(ga[g, :_group_size(groups, g)], f_min, f_max):
            saturated = True
            break
    if saturated:
        if boundary:
            scale = _boundary_scale(ga, groups, f_min, f_max)
        else:
            # The paper's rule: the largest spread of a group down to 2 f_max - 4 f_min.
            largest = 0.0
            for g in range(k):
                s = g_max[g] - g_min[g]
                if g == 0 or s > largest:
                    largest = s
            scale = spread_paper / largest
            if not (scale < 1.0):
                scale = 1.0
        for g in range(k):
            for j in range(_group_size(groups, g)):
                ga[g, j] = scale * ga[g, j]
            g_min[g] = scale * g_min[g]
            g_max[g] = scale * g_max[g]
    tau_used = tau
    any_locked = False
    for i in range(n):
        locked[i] = False
    # Per-group scratch of the largest group's width: the group pieces take their size from ``values``.
    active = np.empty(m, dtype=np.bool_)
    held = np.zeros(m, dtype=np.bool_)
    last = np.empty(m)
    wg = np.empty(m)
    held_sign = np.zeros(m)
    for g in range(k):
        mg = _group_size(groups, g)
        values = ga[g, :mg]
        frg = gf[g, :mg]
        group = groups[g]
        lock_sign_g = lock_sign[g]
        a_min = g_min[g]
        a_max = g_max[g]
        weighted = False
        if use_weights:
            for j in range(mg):
                wg[j] = weights[group[j]]
                if wg[j] != 1.0:
                    weighted = True
        if not weighted:
            s_f = 0.0
            s_a = 0.0
            for j in range(mg):
                s_f += frg[j]
                s_a += values[j]
            phi_q = (s_f - s_a) / mg                      # minimiser of the quadratic part alone
            phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, offsets[g], phi_q, float(mg))   # eq. 77
        else:
            # Weighted eq. 70: the quadratic part's minimiser and slope use the weights.
            w_sum = 0.0
            for j in range(mg):
                w_sum += wg[j]
            s_w = 0.0
            for j in range(mg):
                s_w += wg[j] * (frg[j] - values[j])
            phi_q = s_w / w_sum
            phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, 0.0, phi_q, w_sum)
        out[2 * n + k + g] = phi_t - phi_q
        base_lo = -f_max - a_min                          # eq. 74-75: f_max bounds
        base_hi = f_max - a_max
        lo = base_lo
        hi = base_hi
        n_locks = 0
        for j in range(mg):
            active[j] = lock_sign_g[j] != 0.0
            last[j] = last_sign[group[j]]
            if active[j]:
                n_locks += 1
                x = values[j]
                if lock_sign_g[j] > 0.0:
                    if f_min - x > lo:
                        lo = f_min - x                    # hysteresis: keep a_i + phi >= f_min
                elif -f_min - x < hi:
                    hi = -f_min - x                       # hysteresis: keep a_i + phi <= -f_min
        feasible = lo <= phi_t and phi_t <= hi
        if feasible and f_min > 0.0:
            for j in range(mg):
                y = values[j] + phi_t
                if -f_min < y and y < f_min:
                    feasible = False
                    break
        n_held = 0
        if feasible:
            phi = phi_t
            found = True
            if margin > 0.0:
                phi = _keep_directions(values, last, phi_t, phi_t, base_lo, base_hi, f_min)
            if spare and n_locks > 0:
                phi = _spare_group(values, frg, last, lock_sign_g, active, group, hard, phi, phi_t, lo, hi,
                                   f_min, eps, weighted, wg, held_sign)
        else:
            for j in range(mg):
                held[j] = use_hard and active[j] and hard[group[j]]
                if held[j]:
                    n_held += 1
            found, phi, used = _solve_group(values, frg, active, held, n_held, lock_sign_g, lock_rev[g],
                                            phi_t, lo, hi, base_lo, base_hi, t, f_min, tau, eps, power_on, margin,
                                            last, weighted, wg)
            if used < tau_used:
                tau_used = used
            if not found and n_held > 0 and not clip_held:
                for rest in range(g + 1, k):
                    out[2 * n + k + rest] = offsets[rest]    # the groups not reached keep their warm starts
                return GIVE_UP
            if found and margin > 0.0:
                phi = _keep_directions(values, last, phi, phi_t, base_lo, base_hi, f_min)
            if found and spare and n_held > 0:
                h_lo = base_lo
                h_hi = base_hi
                for j in range(mg):
                    if active[j]:
                        x = values[j]
                        if lock_sign_g[j] > 0.0:
                            if f_min - x > h_lo:
                                h_lo = f_min - x
                        elif -f_min - x < h_hi:
                            h_hi = -f_min - x
                phi = _spare_group(values, frg, last, lock_sign_g, active, group, hard, phi, phi_t, h_lo, h_hi,
                                   f_min, eps, weighted, wg, held_sign)
        for j in range(mg):
            if active[j]:
                locked[group[j]] = True
                any_locked = True
        if not found and n_held > 0:
            # No bias keeps the open-loop rotors' directions even for a scaled command: keep every rotor's
            # direction (no reversal at all), take the bias in the middle of the binding bounds and clip the
            # magnitudes into [f_min, f_max] (a wrench error, reported).
            h_lo = -math.inf
            h_hi = math.inf
            for j in range(mg):
                sign = lock_sign_g[j] if active[j] else (last[j] if last[j] != 0.0 else 1.0)
                held_sign[j] = sign
                x = values[j]
                if sign > 0.0:
                    if f_min - x > h_lo:
                        h_lo = f_min - x
                    if f_max - x < h_hi:
                        h_hi = f_max - x
                else:
                    if -f_max - x > h_lo:
                        h_lo = -f_max - x
                    if -f_min - x < h_hi:
                        h_hi = -f_min - x
            if h_lo <= h_hi:
                phi = phi_t
                if h_lo > phi:
                    phi = h_lo
                if h_hi < phi:
                    phi = h_hi
            else:
                phi = 0.5 * (h_lo + h_hi)
            saturated = True
            for j in range(mg):
                sign = held_sign[j]
                y = sign * (values[j] + phi)
                if f_min > y:
                    y = f_min
                if f_max < y:
                    y = f_max
                out[group[j]] = sign * y
        elif not found:
            # Rounding at the boundary of the attainable set left no feasible bias:
            # keep phi~* and clip magnitudes (reported as saturated).
            phi = phi_t
            saturated = True
            for j in range(mg):
                out[group[j]] = _clip_magnitude(values[j] + phi, f_min, f_max, 1.0)
        else:
            for j in range(mg):
                out[group[j]] = values[j] + phi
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


_JITTED = ("_root", "_nearest", "_power", "_power_cost", "_solve_group", "_keep_directions",
           "_spare_held", "_spare_group", "_phi_nonempty", "_clip_magnitude", "_pattern_scale_intervals",
           "_boundary_scale", "_group_size", "allocate_groups", "rate_prelude")


def warm_constants() -> np.ndarray:
    """A constants vector (``C_*``) of a plausible allocator, for the warm-up calls."""
    c = np.zeros(C_SIZE)
    c[C_F_MIN], c[C_F_MAX], c[C_C_POW], c[C_C_QUAD], c[C_TAU], c[C_EPS] = 0.1, 10.0, 0.075, 1.9, 0.75, 0.95
    c[C_SPREAD_OK], c[C_SPREAD_PAPER], c[C_POWER], c[C_INV_CF] = 9.9, 19.6, 1.0, 1.0
    return c


def warm_up() -> None:
    """Run the kernels once on a dummy problem (compiles or loads the cache), with the argument types
    ControlAllocator passes: the groups kernel (also with clip_held) and the group pieces that its
    failed-rotor path and is_attainable call directly."""
    k = globals()
    n = 8
    groups = np.array([[0, 1, 2, 3], [4, 5, 6, 7]], dtype=np.int64)
    out = np.empty(2 * n + 2 * 2 + 4)
    locked = np.empty(n, dtype=np.bool_)
    args = (np.ones(n), np.ones(n), groups, np.zeros((2, 4)), np.zeros((2, 4)), np.zeros(2), np.ones(n),
            np.zeros(n, dtype=np.bool_), False, np.ones(n), False, 0.0, warm_constants(), out, locked)
    k["allocate_groups"](*args)
    k["allocate_groups"](*args, True)
    a = np.ones(4)
    k["_root"](a, a, 0.075, 1.9, 1.0, 1.0, 0.0, 0.0, 4.0)
    k["_solve_group"](a, a, np.zeros(4, dtype=np.bool_), np.zeros(4, dtype=np.bool_), 0, a, a, 0.0, -1.0, 1.0, -1.0,
                      1.0, 0.0, 0.1, 0.75, 0.95, True, 0.0, a, False, a)
    k["_phi_nonempty"](a, 0.1, 10.0)
    k["_clip_magnitude"](1.0, 0.1, 10.0, 1.0)
    ones = np.ones(n)
    k["rate_prelude"](np.zeros(3), np.zeros(3), ones, ones, ones, np.ones(R_SIZE), np.ones((3, n)),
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
