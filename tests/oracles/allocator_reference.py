"""A frozen copy of the control allocator's former pure-Python path, the oracle its one source is checked against.

omni_allocator.allocation.ControlAllocator solves eq. 72-78 through one source, the functions of
omni_allocator._kernels (compiled, or run by the interpreter).  Until property tests cover the same ground
(feasibility, the brute-force optimum of eq. 76, the eq. 78 power check), the tests keep comparing it with
this independent formulation of the same allocation: plain float arithmetic over lists and tuples, one
group at a time, as the allocator was written before it had one source.  :class:`ReferenceAllocator` keeps
the production class's input checks and hysteresis bookkeeping (reset, the record of directions and
reversal times, the lock cache) and the paths that never had a compiled twin (no null space, a null space
without rotor groups, the pinning and scaling of a failed rotor's group), and replaces the allocation
itself (eq. 72-78 and the §V-G saturation, the open-loop hold).  Not part of the installed project.
"""

from __future__ import annotations

import math
import operator
from typing import Any, Sequence

import numpy as np

from omni_allocator.allocation import AllocationResult, ControlAllocator

# The constants the former path used (equal to omni_allocator._kernels' by test_allocator_kernel.py).
_ROOT_STEP_TOL_N = 1e-11
_ROOT_MAX_ITER = 60
_ROOT_ERR_TOL_N = 1e-10
_POWER_REL_TOL = 1e-12


class ReferenceAllocator(ControlAllocator):
    """ControlAllocator with the former pure-Python allocation (frozen): the oracle of the bit-for-bit tests."""

    def __init__(self, vehicle, *args: Any, **kwargs: Any) -> None:
        groups = vehicle.null_space_groups
        self._groups = [list(g) for g in groups] if groups is not None else None
        self._getters = [_getter(g) for g in self._groups] if self._groups is not None else []
        flat = [i for g in self._groups for i in g] if self._groups is not None else []
        self._order = None if flat == list(range(vehicle.rotor_count)) else flat
        super().__init__(vehicle, *args, **kwargs)
        self._kernel = None

    def _configure(self) -> None:
        super()._configure()
        f_min, f_max = self._f_min, self._f_max
        self._paper_rule = self.params.saturation == "paper" and f_max >= 7.0 * f_min
        self._spread_ok = max(f_max - f_min, 2.0 * f_max - 4.0 * f_min if f_max >= 7.0 * f_min else 0.0)
        self._spread_paper = 2.0 * f_max - 4.0 * f_min
        self._kernel = None

    def _allocate_groups(self, w: np.ndarray, a_arr: np.ndarray, f_arr: np.ndarray, t: float, open_loop,
                         tracking_weight=None) -> AllocationResult:
        """ControlAllocator.allocate's call for a geometry with rotor groups (inputs checked, directions known)."""
        a = a_arr.tolist()
        f_rot = f_arr.tolist()
        if open_loop is None and tracking_weight is None:
            thrust, bias, saturated, scale, locked, tau_used = self._solve_groups(a, f_rot, t)
        else:
            hard = open_loop if open_loop is not None and True in open_loop else None
            weights = None if tracking_weight is None else [float(x) for x in tracking_weight]
            thrust, bias, saturated, scale, locked, tau_used = self._solve_groups(a, f_rot, t, hard, True, weights)
            if thrust is None:
                # Open-loop rotors leave no bias (see the docstring): scale the torque, then the force.
                thrust, bias, saturated, scale, locked, tau_used = self._allocate_held(w, f_rot, t, hard, weights)
        return self._list_result(thrust, bias, saturated, scale, locked, tau_used, t)

    # -- block-structured null space (eq. 72-78) ----------------------------
    def _solve_groups(self, a: list[float], f_rot: list[float], t: float, hard=None, give_up: bool = True,
                         weights: list[float] | None = None):
        """Eq. 72-78 over the rotor groups.  ``hard``: open-loop rotors whose locks are never released;
        when they leave some group without a bias, returns (None, ...) (or, with ``give_up`` False, the
        result with that group's rotors clipped, reported as saturated)."""
        f_min, f_max = self._f_min, self._f_max
        spread_ok = self._spread_ok
        getters = self._getters
        group_a = [get(a) for get in getters]
        extremes = [(min(values), max(values)) for values in group_a]
        scale = 1.0
        saturated = False
        # §V-G: is the command attainable?  Cheap spread test first, exact check only if needed.
        for values, (a_min, a_max) in zip(group_a, extremes):
            if a_max - a_min > spread_ok and not _phi_nonempty(values, f_min, f_max):
                saturated = True
                break
        if saturated:
            scale = self._saturation_scale(group_a)
            group_a = [tuple([scale * x for x in values]) for values in group_a]
            extremes = [(scale * lo, scale * hi) for lo, hi in extremes]
        if t < self._lock_cache_until and not self._lock_stale:
            group_locks = self._lock_cache
        else:
            group_locks = self._group_locks(t)
        bias = []
        tau_used = self._tau
        thrust: list[float] = []
        locked_out: list[bool] | None = None
        c_pow, c_quad = self._c_pow, self._c_quad
        offsets = self._offsets
        for k, (get, values, (a_min, a_max)) in enumerate(zip(getters, group_a, extremes)):
            frg = get(f_rot)
            wg = None if weights is None else _weights_or_none(get(weights))
            if wg is None:
                phi_q = (sum(frg) - sum(values)) / len(values)
                phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, float(offsets[k]), phi_q)   # eq. 77: phi~*
            else:
                # Weighted eq. 70: the quadratic part's minimiser and slope use the weights.
                w_sum = sum(wg)
                phi_q = sum(w * (f - x) for w, f, x in zip(wg, frg, values)) / w_sum
                phi_t = _root(values, frg, c_pow, c_quad, a_min, a_max, 0.0, phi_q, w_sum)
            offsets[k] = phi_t - phi_q
            base_lo = -f_max - a_min                                  # eq. 74-75: f_max bounds
            base_hi = f_max - a_max
            lo, hi = base_lo, base_hi
            locks = group_locks[k]
            for pos, sign, _ in locks:
                x = values[pos]
                if sign > 0.0:
                    if f_min - x > lo:
                        lo = f_min - x    # hysteresis: keep a_i + phi >= f_min
                elif -f_min - x < hi:
                    hi = -f_min - x       # hysteresis: keep a_i + phi <= -f_min
            ys = [x + phi_t for x in values]
            feasible = lo <= phi_t <= hi
            if feasible and f_min > 0.0:
                for y in ys:
                    if -f_min < y < f_min:
                        feasible = False
                        break
            if feasible:
                phi = phi_t
                if self._drag_margin > 0.0:
                    last_sign = self._last_sign.tolist()
                    last = [last_sign[i] for i in self._groups[k]]
                    phi = _keep_directions(values, last, phi_t, phi_t, base_lo, base_hi, f_min)
                if self._spare_held and hard is not None and locks:
                    phi = self._spare_held_rotors(k, values, frg, wg, locks, hard, phi, phi_t, lo, hi)
                if phi != phi_t:
                    ys = [x + phi for x in values]
                thrust.extend(ys)
                bias.append(phi)
                if locks:
                    if locked_out is None:
                        locked_out = [False] * self._n
                    group = self._groups[k]
                    for pos, _, _ in locks:
                        locked_out[group[pos]] = True
                continue
            else:
                held = None
                if hard is not None and locks:
                    group = self._groups[k]
                    held = [pos for pos, _, _ in locks if hard[group[pos]]]
                last = None
                if self._drag_margin > 0.0:
                    last_sign = self._last_sign.tolist()
                    last = [last_sign[i] for i in self._groups[k]]
                phi, used, locks = self._solve_group(values, frg, locks, phi_t, lo, hi, base_lo, base_hi, t, held,
                                                     wg, last)
                if phi is not None and last is not None:
                    phi = _keep_directions(values, last, phi, phi_t, base_lo, base_hi, f_min)
                if phi is not None and held and self._spare_held:
                    h_lo, h_hi = base_lo, base_hi
                    for pos, sign, _ in locks:
                        x = values[pos]
                        if sign > 0.0:
                            if f_min - x > h_lo:
                                h_lo = f_min - x
                        elif -f_min - x < h_hi:
                            h_hi = -f_min - x
                    phi = self._spare_held_rotors(k, values, frg, wg, locks, hard, phi, phi_t, h_lo, h_hi)
                if used < tau_used:
                    tau_used = used
                if phi is None and held:
                    if give_up:
                        return None, None, None, None, None, None
                    # No bias keeps the open-loop rotors' directions even for a scaled command: keep every
                    # rotor's direction (no reversal at all), take the bias in the middle of the binding
                    # bounds and clip the magnitudes into [f_min, f_max] (a wrench error, reported).
                    group = self._groups[k]
                    last = self._last_sign.tolist()
                    signs = [last[i] or 1.0 for i in group]
                    for pos, sign, _ in locks:
                        signs[pos] = sign
                    h_lo, h_hi = -math.inf, math.inf
                    for x, sign in zip(values, signs):
                        if sign > 0.0:
                            h_lo = max(h_lo, f_min - x)
                            h_hi = min(h_hi, f_max - x)
                        else:
                            h_lo = max(h_lo, -f_max - x)
                            h_hi = min(h_hi, -f_min - x)
                    phi = min(max(phi_t, h_lo), h_hi) if h_lo <= h_hi else 0.5 * (h_lo + h_hi)
                    saturated = True
                    thrust.extend([sign * min(max(sign * (x + phi), f_min), f_max)
                                   for x, sign in zip(values, signs)])
                    bias.append(phi)
                    if locked_out is None:
                        locked_out = [False] * self._n
                    for pos, _, _ in locks:
                        locked_out[group[pos]] = True
                    continue
            if locks:
                if locked_out is None:
                    locked_out = [False] * self._n
                group = self._groups[k]
                for pos, _, _ in locks:
                    locked_out[group[pos]] = True
            if phi is None:
                # Rounding at the boundary of the attainable set left no feasible bias:
                # keep phi~* and clip magnitudes (reported as saturated).
                phi = phi_t
                saturated = True
                thrust.extend([_clip_magnitude(x + phi, f_min, f_max, 1.0) for x in values])
            else:
                thrust.extend([x + phi for x in values])
            bias.append(phi)
        if self._order is not None:
            ordered = [0.0] * self._n
            for i, f in zip(self._order, thrust):
                ordered[i] = f
            thrust = ordered
        return thrust, bias, saturated, scale, locked_out, tau_used

    def _spare_held_rotors(self, k: int, values, frg, wg, locks, hard, phi: float, phi_t: float, lo: float,
                           hi: float) -> float:
        """Group ``k``'s bias ``phi`` after :func:`_spare_held` with the signs of its held locks (those of
        rotors in ``hard``); ``lo``/``hi``: the bounds of eq. 74-75 and of the locks kept."""
        group = self._groups[k]
        held_sign = [0.0] * len(values)
        any_held = False
        for pos, sign, _ in locks:
            if hard[group[pos]]:
                held_sign[pos] = sign
                any_held = True
        if not any_held:
            return phi
        last_sign = self._last_sign.tolist()
        last = [last_sign[i] for i in group]
        return _spare_held(values, last, held_sign, phi, phi_t, lo, hi, self._f_min, frg, self._eps, wg)

    def _allocate_held(self, w: np.ndarray, f_rot: list[float], t: float, hard, weights):
        """Open-loop rotors left some group without a bias: the largest torque scale s (then force scale)
        for which every group has one, by bisection (feasibility is checked per group, cheap); at s = 0 of
        both, the clipped allocation.  The result reports ``scale`` = the smaller of the two factors."""
        pinv = self._pinv_eff
        a_force = (pinv[:, :3] @ w[:3]).tolist()
        a_torque = (pinv[:, 3:] @ w[3:]).tolist()

        def attempt(s_torque: float, s_force: float):
            a = [s_force * x + s_torque * y for x, y in zip(a_force, a_torque)]
            return self._solve_groups(a, f_rot, t, hard, True, weights)

        result = attempt(0.0, 1.0)
        if result[0] is not None:
            lo_s, hi_s, best, force = 0.0, 1.0, result, True
        else:
            result = attempt(0.0, 0.0)
            if result[0] is None:
                # Not even hovering in place keeps them: clip (no reversal of an open-loop rotor).
                thrust, bias, _, scale, locked, tau_used = self._solve_groups(
                    [x + y for x, y in zip(a_force, a_torque)], f_rot, t, hard, False, weights)
                return thrust, bias, True, scale, locked, tau_used
            lo_s, hi_s, best, force = 0.0, 1.0, result, False
        for _ in range(12):   # 1/4096 of the command: finer is lost in the rotors' noise
            mid = 0.5 * (lo_s + hi_s)
            candidate = attempt(mid, 1.0) if force else attempt(0.0, mid)
            if candidate[0] is not None:
                lo_s, best = mid, candidate
            else:
                hi_s = mid
        thrust, bias, _, scale, locked, tau_used = best
        return thrust, bias, True, min(scale, lo_s), locked, tau_used

    def _solve_group(self, a: Sequence[float], f_rot: Sequence[float], locks: list[tuple[int, float, float]],
                     phi_t: float, lo: float, hi: float, base_lo: float, base_hi: float, t: float,
                     held: list[int] | None = None, weights: Sequence[float] | None = None,
                     last: Sequence[float] | None = None):
        """Eq. 76-78 for one group when phi~* is not in Phi_hyst: (phi*, tau_hyst used, locks kept).

        ``lo``/``hi`` bound phi by f_max and the hysteresis ``locks``, ``base_lo``/``base_hi`` by
        f_max only.  The optimum of the convex J over Phi_hyst (a union of intervals) is one of the
        two feasible points next to phi~*.  phi* is None if even Phi (no hysteresis) is empty.
        """
        f_min = self._f_min
        tau_used = self._tau
        while True:
            right = _nearest_right(a, phi_t if phi_t > lo else lo, hi, f_min)
            left = _nearest_left(a, phi_t if phi_t < hi else hi, lo, f_min)
            if right is not None or left is not None:
                break
            if not locks:
                return None, tau_used, locks
            if held:
                # Open-loop rotors (``held`` positions) keep their locks: shrink only over the others.
                ages = [t - reversal for pos, _, reversal in locks if pos not in held]
                if not ages:
                    return None, tau_used, locks
                tau_used = max(ages)
                locks = [lock for lock in locks if lock[0] in held or t - lock[2] < tau_used]
            else:
                # Phi_hyst is empty: shrink tau_hyst to the age of the oldest lock, which releases it
                # (and any as old), as lowering tau_hyst toward 0 does (§V-E).
                tau_used = max(t - reversal for _, _, reversal in locks)
                locks = [lock for lock in locks if t - lock[2] < tau_used]
            lo, hi = base_lo, base_hi
            for pos, sign, _ in locks:
                if sign > 0.0:
                    lo = max(lo, f_min - a[pos])
                else:
                    hi = min(hi, -f_min - a[pos])
            if lo <= phi_t <= hi and all(not (-f_min < x + phi_t < f_min) for x in a):
                return phi_t, tau_used, locks
        if left is None:
            return right, tau_used, locks
        if right is None:
            return left, tau_used, locks
        margin = self._drag_margin
        if margin > 0.0 and last is not None:
            # A jump that reverses a rotor while leaving another rotor of the group just outside its hole on
            # the side being left drags that one over a tick later: two rotors of one group in the open-loop
            # band at once, which leaves the group's bias no freedom to carry their thrust (§VII).  Prefer
            # the candidate that reverses nothing then (it is feasible, only eq. 78 / the cost prefer the jump).
            left_rev = [i for i, x in enumerate(a) if last[i] != 0.0 and (x + left) * last[i] < 0.0]
            right_rev = [i for i, x in enumerate(a) if last[i] != 0.0 and (x + right) * last[i] < 0.0]
            if bool(left_rev) != bool(right_rev):
                jump, rev, stay = (left, left_rev, right) if left_rev else (right, right_rev, left)
                side = last[rev[0]]
                if any(i not in rev and last[i] == side and abs(x + jump) < f_min + margin
                       for i, x in enumerate(a)):
                    return stay, tau_used, locks
        eps = self._eps
        p_left, j_left = _power_cost(a, f_rot, left, eps, weights)
        p_right, j_right = _power_cost(a, f_rot, right, eps, weights)
        if self._power:
            # Eq. 78: only biases needing no more power than the unconstrained optimum, if any.
            limit = _power(a, phi_t) * (1.0 + _POWER_REL_TOL) + 1e-15
            left_ok = p_left <= limit
            right_ok = p_right <= limit
            if left_ok != right_ok:
                return (left if left_ok else right), tau_used, locks
        return (left if j_left <= j_right else right), tau_used, locks

    def _saturation_scale(self, group_a: list[list[float]]) -> float:
        """§V-G: the factor by which an unattainable command is scaled down."""
        f_min, f_max = self._f_min, self._f_max
        if self._paper_rule:
            spreads = [max(v) - min(v) for v in group_a]
            scale = min(1.0, self._spread_paper / max(spreads))
            return scale
        return _boundary_scale(group_a, f_min, f_max)


    # -- failed rotors: the pinning and its scaling are the allocator's; its free groups' eq. 76-78 -------
    def _group_root(self, values: list[float], f_rot: list[float], weights: list[float] | None) -> float:
        wg = None if weights is None else _weights_or_none(weights)
        a_min, a_max = min(values), max(values)
        if wg is None:
            phi_q = (sum(f_rot) - sum(values)) / len(values)
            return _root(values, f_rot, self._c_pow, self._c_quad, a_min, a_max, 0.0, phi_q)
        w_sum = sum(wg)
        phi_q = sum(x * (f - y) for x, f, y in zip(wg, f_rot, values)) / w_sum
        return _root(values, f_rot, self._c_pow, self._c_quad, a_min, a_max, 0.0, phi_q, w_sum)

    def _group_solve(self, values, f_rot, weights, locks, phi_t, lo, hi, base_lo, base_hi, t, last):
        wg = None if weights is None else _weights_or_none(weights)
        phi, used, kept = self._solve_group(values, f_rot, locks, phi_t, lo, hi, base_lo, base_hi, t, None, wg,
                                            last if self._drag_margin > 0.0 else None)
        return phi is not None, phi, used, [pos for pos, _, _ in kept]





# -- scalar pieces (plain floats: 4-element loops) ------------------------------
def _getter(indices: Sequence[int]):
    """A function returning the entries ``indices`` of a sequence as a tuple."""
    if len(indices) == 1:
        index = indices[0]
        return lambda values: (values[index],)
    return operator.itemgetter(*indices)


def _root(a: Sequence[float], f_rot: Sequence[float], c_pow: float, c_quad: float,
          a_min: float | None = None, a_max: float | None = None, offset: float = 0.0,
          phi_q: float | None = None, weight_sum: float | None = None) -> float:
    """Root of eq. 77 (with the sign): the unconstrained minimiser phi~* of eq. 76.

    J'(phi) = c_pow sum sgn(y_i) |y_i|^1/2 + c_quad sum (y_i - f_rot,i), y_i = a_i + phi, is strictly
    increasing.  Safeguarded Newton (Numerical Recipes' rtsafe): a Newton step is taken when it stays
    inside the bracket and shrinks the step fast enough, else the bracket is bisected.  Newton stops
    when the predicted error after the step, |J'''| step^2 / (2 J''), is below 1e-10 N.  The
    iteration starts at phi_q + ``offset``, phi_q being the minimiser of the quadratic part alone: the
    caller passes the previous call's phi~* - phi_q, which is nearly unchanged between 2 ms steps.
    """
    m = len(a)
    if phi_q is None:
        phi_q = (sum(f_rot) - sum(a)) / m    # minimiser of the quadratic part alone
    slope_q = c_quad * (m if weight_sum is None else weight_sum)   # weighted eq. 70: c_quad sum w_i
    if c_pow == 0.0:
        return phi_q
    sqrt = math.sqrt
    if a_min is None or a_max is None:
        a_min, a_max = min(a), max(a)
    # Bracket: below min(phi_q, -max a) both parts of J' are <= 0, above max(phi_q, -min a) both >= 0.
    lo = phi_q if phi_q < -a_max else -a_max
    hi = phi_q if phi_q > -a_min else -a_min
    x = phi_q + offset
    if not lo <= x <= hi:
        x = phi_q
    dx_old = hi - lo
    dx = dx_old
    for _ in range(_ROOT_MAX_ITER):
        g = 0.0   # sum sgn(y)|y|^1/2
        h = 0.0   # sum 1/(2|y|^1/2), the derivative of g
        kink = False
        for ai in a:
            y = ai + x
            if y > 0.0:
                r = sqrt(y)
                g += r
            elif y < 0.0:
                r = sqrt(-y)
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
        if hi - lo <= _ROOT_STEP_TOL_N:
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
        if not (lo < newton < hi) or abs(2.0 * step) > abs(dx_old):
            dx_old = dx
            dx = 0.5 * (hi - lo)
            x = lo + dx
        else:
            dx_old = dx
            dx = step
            x = newton
            # Newton's error after this step is about |J'''| step^2 / (2 J''); |J'''| <= 2 c_pow sum u^3
            # <= 2 c_pow h^3 with u = 1/(2|y|^1/2) >= 0, a bound that needs no extra sum.
            if c_pow * h * h * h * step * step <= _ROOT_ERR_TOL_N * dd and abs(step) < 1e-3:
                return x
    return x


def _keep_directions(a: Sequence[float], last: Sequence[float], phi: float, phi_t: float, base_lo: float,
                     base_hi: float, f_min: float) -> float:
    """The group's bias ``phi``, unless it reverses two of the group's rotors at once (relative to their
    directions ``last``): then the bias nearest phi~* that keeps every direction, if one exists (with the
    drag margin on, see AllocatorParams.reversal_drag_margin_N).

    Two rotors of one group in the open-loop band together leave the group's bias no freedom to carry
    their thrust (§VII).  The drag margin stops a jump that drags a second rotor over a tick later; this
    stops the jump (or the move of phi~* itself) that takes both over in the same tick.  The nearest-
    candidate choice of eq. 76-78 cannot see the bias that keeps them: it lies beyond their holes.
    Nothing is kept when no bias keeps every direction.
    """
    count = 0
    for s, x in zip(last, a):
        if s != 0.0 and (x + phi) * s < 0.0:
            count += 1
    if count < 2:
        return phi
    lo, hi = base_lo, base_hi
    for s, x in zip(last, a):
        if s > 0.0:
            lo = max(lo, f_min - x)
        elif s < 0.0:
            hi = min(hi, -f_min - x)
    if lo > hi:
        return phi
    return min(max(phi_t, lo), hi)


def _spare_held(a: Sequence[float], last: Sequence[float], held_sign: Sequence[float], phi: float, phi_t: float,
                lo: float, hi: float, f_min: float, f_rot: Sequence[float], eps: float,
                weights: Sequence[float] | None) -> float:
    """The group's bias ``phi``, unless it reverses a rotor (relative to its direction ``last``) away from the
    direction ``held_sign`` of a held rotor of the group (the lock of a rotor in the open-loop band, never
    released): then the feasible bias in [lo, hi] nearest phi~* on either side (the cheaper by eq. 76) that
    keeps the direction of every such rotor, if one exists (AllocatorParams.no_reversal_against_held).

    Why: after such a reversal the group holds two opposite locks, a_i + phi >= f_min and a_j + phi <= -f_min
    (eq. 74-75 with the hysteresis): Phi_hyst is empty as soon as a_i - a_j < 2 f_min, and since the held lock
    is never released the command's torque is scaled down until one of the locks expires -- up to tau_hyst
    with little torque, the attitude error grows, and the expiry releases the bias in one large jump that
    reverses fast rotors (seed 7 of hover-attitudes, §VII).  Locks of one sign only bound phi on one side and
    never conflict.
    """
    c_lo, c_hi = lo, hi
    constrained = False
    m = len(a)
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
    right = _nearest_right(a, phi_t if phi_t > c_lo else c_lo, c_hi, f_min)
    left = _nearest_left(a, phi_t if phi_t < c_hi else c_hi, c_lo, f_min)
    if left is None:
        return phi if right is None else right
    if right is None:
        return left
    _, j_left = _power_cost(a, f_rot, left, eps, weights)
    _, j_right = _power_cost(a, f_rot, right, eps, weights)
    return left if j_left <= j_right else right


def _weights_or_none(weights: Sequence[float]) -> Sequence[float] | None:
    """A group's eq. 70 weights, or None when they are all 1 (the unweighted path)."""
    return None if all(x == 1.0 for x in weights) else weights


def _nearest_right(a: Sequence[float], x: float, hi: float, f_min: float) -> float | None:
    """Smallest phi >= x, phi <= hi, outside every hole (-f_min - a_i, f_min - a_i); None if none."""
    moved = True
    while moved:
        moved = False
        for ai in a:
            if -f_min - ai < x < f_min - ai:
                x = f_min - ai
                moved = True
    return x if x <= hi else None


def _nearest_left(a: Sequence[float], x: float, lo: float, f_min: float) -> float | None:
    """Largest phi <= x, phi >= lo, outside every hole; None if none."""
    moved = True
    while moved:
        moved = False
        for ai in a:
            if -f_min - ai < x < f_min - ai:
                x = -f_min - ai
                moved = True
    return x if x >= lo else None


def _phi_nonempty(a: Sequence[float], f_min: float, f_max: float) -> bool:
    """Eq. 74-75: is there a bias phi with f_min <= |a_i + phi| <= f_max for every rotor of the group?"""
    lo = -f_max - min(a)
    hi = f_max - max(a)
    if lo > hi:
        return False
    return _nearest_right(a, lo, hi, f_min) is not None


def _power(a: Sequence[float], phi: float) -> float:
    """Eq. 69 for one group: sum |a_i + phi|^(3/2)."""
    total = 0.0
    for ai in a:
        y = abs(ai + phi)
        total += y * math.sqrt(y)
    return total


def _power_cost(a: Sequence[float], f_rot: Sequence[float], phi: float, eps: float,
                weights: Sequence[float] | None = None) -> tuple[float, float]:
    """Eq. 69 and eq. 76 (eq. 70 weighted by ``weights`` if given) for one group at bias phi, in one pass."""
    power = 0.0
    track = 0.0
    if weights is not None:
        for ai, fr, wi in zip(a, f_rot, weights):
            y = ai + phi
            ya = abs(y)
            power += ya * math.sqrt(ya)
            track += wi * (y - fr) * (y - fr)
        return power, (1.0 - eps) * power + eps * track
    for ai, fr in zip(a, f_rot):
        y = ai + phi
        ya = abs(y)
        power += ya * math.sqrt(ya)
        track += (y - fr) * (y - fr)
    return power, (1.0 - eps) * power + eps * track


def _clip_magnitude(x: float, f_min: float, f_max: float, sign_hint: float) -> float:
    """Clip |x| into [f_min, f_max]; a zero thrust takes the last direction of rotation (or +)."""
    sign = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (sign_hint or 1.0))
    return sign * min(max(abs(x), f_min), f_max)


def _pattern_scale_intervals(a: Sequence[float], f_min: float, f_max: float) -> list[tuple[float, float]]:
    """Scales s > 0 for which s*a has a feasible bias, as intervals, one per sign pattern.

    With a sorted ascending (b_1..b_m), the only sign patterns worth trying put the k smallest rotors
    negative.  Pattern k is feasible iff the negatives and the positives each spread by at most
    f_max - f_min, the whole group by at most 2 f_max (both present), and the gap between the largest
    negative and the smallest positive is at least 2 f_min: linear conditions in s.
    """
    b = sorted(a)
    m = len(b)
    out = []
    for k in range(m + 1):
        s_lo, s_hi = 0.0, math.inf
        if k >= 1 and b[k - 1] > b[0]:
            s_hi = min(s_hi, (f_max - f_min) / (b[k - 1] - b[0]))
        if k < m and b[m - 1] > b[k]:
            s_hi = min(s_hi, (f_max - f_min) / (b[m - 1] - b[k]))
        if 0 < k < m:
            if b[m - 1] > b[0]:
                s_hi = min(s_hi, 2.0 * f_max / (b[m - 1] - b[0]))
            gap = b[k] - b[k - 1]
            if gap <= 0.0:
                if f_min > 0.0:
                    continue
            else:
                s_lo = max(s_lo, 2.0 * f_min / gap)
        if s_lo <= s_hi:
            out.append((s_lo, s_hi))
    return out


def _boundary_scale(group_a: Sequence[Sequence[float]], f_min: float, f_max: float) -> float:
    """Largest s in (0, 1] such that s*v is attainable (every group has a feasible bias)."""
    per_group = [_pattern_scale_intervals(values, f_min, f_max) for values in group_a]
    candidates = sorted({min(1.0, hi) for intervals in per_group for _, hi in intervals}, reverse=True)
    for s in candidates:
        if s <= 0.0:
            continue
        if all(any(lo <= s <= hi for lo, hi in intervals) for intervals in per_group):
            # Step inside by a hair so rounding does not put the bias set on the wrong side of empty.
            inside = s * (1.0 - 1e-12)
            if all(_phi_nonempty([inside * x for x in values], f_min, f_max) for values in group_a):
                return inside
            return s
    return 0.0
