"""The onboard 500 Hz tick compiled whole: eq. 68 + flags + lead, then eq. 72-79 (omni_allocator.rate).

:func:`onboard_tick` is one tick of :meth:`omni_allocator.rate.OnboardRateLoop.step` for its
common case -- cascaded law, compiled prelude (``_kernels.rate_prelude``), fresh command, the
allocator's compiled groups kernel (``_kernels.allocate_groups``) -- including the Python glue
around those two kernels (the wrench, the open-loop band handed to the allocator as its hold,
the tracking weights of uncontrolled rotors, the lock set of eq. 71's hysteresis, the
directions of rotation and reversal times, the last thrusts and speed commands, the
redistribution of what uncontrolled rotors miss).  It calls the very kernels the Python
path calls and does the glue operation for operation like it, so both give the same floats.

Every other tick (stale command or safe hold, a non-finite input, the allocator kernel's
GIVE_UP, an uncontrolled-rotor pattern whose pseudo-inverse the Python path has not computed
yet, the first tick after a reset) is not done here: the tick returns BAIL *before changing
anything* and the caller runs the Python path.

The state it keeps is a flat float64 vector ``s`` (offsets from :func:`layout`): the loop's
command and flags, the allocator's scalars, then per rotor the last thrusts and speed
commands, the directions of rotation and reversal times, the per-group warm starts, and the
outputs of the last tick.  The allocator keeps its directions, reversal times and warm starts in
views of that vector (ControlAllocator.share_hysteresis), so both paths read and write the same
floats; the rest :class:`CompiledTick` (and :class:`omni_harness._segment.OnboardSegment` through it)
copies from and to the Python objects when the path changes.

Matrix products (B^+ v of eq. 73, B f of the reported wrench, the redistribution's) use
``np.dot`` on arrays in numpy's memory layout (``B[:, unc]`` is column-major), so it makes the
same BLAS call as numpy's ``@``, FMA and summation order included: bit-for-bit on this stack
(tests/unit/omni_allocator/test_rate_tick.py tick by tick, tests/closed_loop/test_segment.py whole closed-loop runs).
"""

from __future__ import annotations

import math

import numpy as np

from omni_allocator import _kernels as ak
from omni_model.jit import KernelLoader

# scalar slots of the state vector
S_THRUST_CMD = 0          # 3: the offboard thrust command (N, body)
S_OMEGA_CMD = 3           # 3: the clipped rate command (rad/s)
S_CMD_TIME = 6            # time of the last command (s)
S_SAFE_HOLD = 7           # 1.0 while the loop holds (the Python path owns that state)
S_PRIMED = 8              # 1.0 once a tick ran (last_result is not None)
S_LAST_T = 9              # allocator: time of the last allocation
S_LATEST_REV = 10         # allocator: latest reversal time
S_SIGNS_KNOWN = 11        # allocator: directions of rotation known
S_TICKS = 12              # ticks done here since the last sync
S_DIRTY = 13              # 1.0: the Python objects are behind this vector
S_SCALE = 14              # last tick: scale of the command (§V-G)
S_SATURATED = 15          # last tick: saturated
S_TAU = 16                # last tick: tau_hyst used
S_ANY_LOCKED = 17         # last tick: some rotor locked
S_HAS_LAST_SPEED = 18     # the speeds block holds the last tick's measured speeds (OnboardRateLoop._last_speed)
S_SCALARS = 19

# constants vector ``p`` of the tick (besides the prelude's and the allocator's own)
P_TIMEOUT, P_HOLD_OPEN_LOOP, P_MARGIN, P_WEIGHT, P_CF, P_F_MIN, P_F_MAX, P_DT, P_SIZE = range(9)

# status
OK, BAIL = 0, 1


def layout(n: int, k: int) -> dict[str, int]:
    """Offsets of the per-rotor blocks in the state vector for ``n`` rotors in ``k`` groups."""
    o = {}
    at = S_SCALARS
    for name, size in (("last_thrust", n), ("last_speed_cmd", n), ("last_sign", n), ("last_reversal", n),
                       ("offsets", k), ("wrench_cmd", 6), ("wrench", 6), ("bias", k), ("locked", n),
                       ("open_loop", n), ("speeds", n), ("unc", n), ("out_thrust", n), ("out_speed", n)):
        o[name] = at
        at += size
    o["size"] = at
    return o


def onboard_tick(t, omega, speeds, s, p, rc, momentum, spin, ac, groups, pinv_eff, b_eff, b_map, pinv_table,
                 pinv_ok, lock_sign, lock_rev, flags, torque, out, locked, zeros_n, no_hard,
                 weights):  # pragma: no cover (compiled)
    """One tick at ``t`` from the gyro ``omega`` (3) and rotor ``speeds`` (n); OK (``s`` updated) or BAIL.

    ``p``: P_* constants; ``rc``/``momentum``/``spin``: the prelude's (OnboardRateLoop._prelude_constants,
    the rate controller's momentum map, J_rot h_i n_i); ``ac``/``groups``/``pinv_eff``/``b_eff``: the
    allocator's kernel constants, groups and efficacy-scaled maps; ``b_map`` the wrench map (6, n) and
    ``pinv_table``/``pinv_ok`` the rate loop's redistribution pseudo-inverses by uncontrolled-rotor
    bit mask (rows of the controlled rotors; ``pinv_ok`` 1: C-contiguous, 2: column-major, as numpy
    had it, 0: not there yet, a BAIL; filled from OnboardRateLoop._pinv_cache); the rest is scratch
    (``weights`` (n) included).  The tick's commands go to
    the out_thrust / out_speed blocks, the allocator's own result to last_thrust / last_speed_cmd.
    """
    n = speeds.shape[0]
    k = groups.shape[0]
    m = groups.shape[1]
    o_thrust = S_SCALARS
    o_speed = o_thrust + n
    o_sign = o_speed + n
    o_rev = o_sign + n
    o_off = o_rev + n
    o_wcmd = o_off + k
    o_wrench = o_wcmd + 6
    o_bias = o_wrench + 6
    o_locked = o_bias + k
    o_open = o_locked + n
    o_speeds = o_open + n
    o_unc = o_speeds + n
    o_out_thrust = o_unc + n
    o_out_speed = o_out_thrust + n
    # OnboardRateLoop.step: a stale command (safe hold) and the first tick run the Python path.
    if s[S_PRIMED] == 0.0 or s[S_SAFE_HOLD] != 0.0 or (t - s[S_CMD_TIME]) > p[P_TIMEOUT]:
        return BAIL
    last_thrust = s[o_thrust:o_thrust + n]
    last_speed_cmd = s[o_speed:o_speed + n]
    if not ak.rate_prelude(s[S_OMEGA_CMD:S_OMEGA_CMD + 3], omega, speeds, last_speed_cmd, last_thrust, rc, momentum,
                           spin, torque, flags):
        return BAIL                       # not finite: the Python path raises
    # Uncontrolled rotors (OnboardRateLoop._allocate_tick): eq. 70 about their measured thrust with a large
    # weight, then the redistribution of what they miss (needs the pseudo-inverse of the pattern).
    mask = 0
    n_ctrl = 0
    for i in range(n):
        if flags[i]:
            mask |= 1 << i
        else:
            n_ctrl += 1
    any_unc = mask != 0
    if any_unc and n_ctrl >= 3 and pinv_ok[mask] == 0:
        return BAIL
    f_all = last_thrust
    use_weights = False
    if any_unc and p[P_WEIGHT] > 0.0:
        f_all = last_thrust.copy()
        cf = p[P_CF]
        for i in range(n):
            weights[i] = 1.0
            if flags[i]:
                w = speeds[i]
                f_all[i] = cf * w * abs(w)
                weights[i] = p[P_WEIGHT]
        use_weights = True
    hard = False
    if p[P_HOLD_OPEN_LOOP] != 0.0:
        for i in range(n):
            if flags[n + i]:
                hard = True
    # ControlAllocator.allocate: the compiled path needs known directions and time not going back.
    last_t = s[S_LAST_T]
    if s[S_SIGNS_KNOWN] == 0.0 or not (t >= last_t):
        return BAIL
    wrench = np.empty(6)
    wrench[0] = s[S_THRUST_CMD]
    wrench[1] = s[S_THRUST_CMD + 1]
    wrench[2] = s[S_THRUST_CMD + 2]
    wrench[3] = torque[0]
    wrench[4] = torque[1]
    wrench[5] = torque[2]
    a = np.dot(pinv_eff, wrench)          # eq. 73, efficacy-compensated
    # The hysteresis locks (ControlAllocator._group_locks): rotors that reversed within tau_hyst.
    tau = ac[ak.C_TAU]
    for g in range(k):
        for j in range(m):
            i = groups[g, j]
            sign = s[o_sign + i]
            rev = s[o_rev + i]
            if t - rev < tau and sign != 0.0:
                lock_sign[g, j] = sign
                lock_rev[g, j] = rev
            else:
                lock_sign[g, j] = 0.0
                lock_rev[g, j] = 0.0
    # The directions of rotation, for the drag margin and no_reversal_against_held (the allocator's constants).
    last_sign = s[o_sign:o_sign + n] if p[P_MARGIN] > 0.0 or ac[ak.C_SPARE] != 0.0 else zeros_n
    status = ak.allocate_groups(a, f_all, groups, lock_sign, lock_rev, s[o_off:o_off + k], last_sign,
                                flags[n:] if hard else no_hard, hard, weights, use_weights, t, ac, out, locked)
    if status != ak.OK:
        return BAIL                       # not finite, or the open-loop hold needs the reference's scaling
    # -- commit (ControlAllocator._run_kernel and _result, then OnboardRateLoop._allocate_tick) --
    for g in range(k):
        s[o_off + g] = out[2 * n + k + g]
    for i in range(n):
        f = out[i]
        if f == 0.0:
            continue
        sg = 1.0 if f > 0.0 else -1.0
        if sg != s[o_sign + i]:
            if s[o_sign + i] != 0.0:
                s[o_rev + i] = t
                s[S_LATEST_REV] = t
            s[o_sign + i] = sg
    s[S_LAST_T] = t
    achieved = np.dot(b_eff, out[:n])
    for i in range(n):
        s[o_out_thrust + i] = out[i]
        s[o_out_speed + i] = out[n + i]
    if any_unc and n_ctrl >= 3:
        # OnboardRateLoop._redistribute: the least-norm change of the controlled rotors' thrusts that
        # produces the thrust deficit and reaction torque of the uncontrolled ones (same products, same order).
        cf = p[P_CF]
        n_unc = n - n_ctrl
        # numpy's B[:, unc] is column-major: built as its transpose so np.dot calls the same BLAS routine
        b_unc_t = np.empty((n_unc, 6))
        deficit = np.empty(n_unc)
        col = 0
        for i in range(n):
            if flags[i]:
                for r in range(6):
                    b_unc_t[col, r] = b_map[r, i]
                w = speeds[i]
                deficit[col] = out[i] - cf * w * abs(w)
                col += 1
        missing = np.dot(b_unc_t.T, deficit)
        dt = p[P_DT]
        if s[S_HAS_LAST_SPEED] != 0.0 and dt > 0.0:
            spin_unc_t = np.empty((n_unc, 3))
            change = np.empty(n_unc)
            col = 0
            for i in range(n):
                if flags[i]:
                    for r in range(3):
                        spin_unc_t[col, r] = spin[r, i]
                    change[col] = (speeds[i] - s[o_speeds + i]) / dt
                    col += 1
            reaction = np.dot(spin_unc_t.T, change)
            for r in range(3):
                missing[3 + r] += reaction[r]
        if pinv_ok[mask] == 1:            # a C-contiguous pseudo-inverse (n_ctrl, 6)
            pinv = np.empty((n_ctrl, 6))
            for r in range(n_ctrl):
                for c in range(6):
                    pinv[r, c] = pinv_table[mask, r, c]
            correction = np.dot(pinv, missing)
        else:                             # column-major: stored transposed, used as numpy uses it
            pinv_t = np.empty((6, n_ctrl))
            for r in range(n_ctrl):
                for c in range(6):
                    pinv_t[c, r] = pinv_table[mask, r, c]
            correction = np.dot(pinv_t.T, missing)
        f_min = p[P_F_MIN]
        f_max = p[P_F_MAX]
        col = 0
        for i in range(n):
            if not flags[i]:
                f = out[i]
                x = f + correction[col]
                sign = 1.0 if f >= 0.0 else -1.0
                x = sign * min(max(sign * x, f_min), f_max)
                s[o_out_thrust + i] = x
                sg = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
                s[o_out_speed + i] = sg * math.sqrt(abs(x) / cf)
                col += 1
    for i in range(n):
        s[o_thrust + i] = out[i]
        s[o_speed + i] = out[n + i]
        s[o_open + i] = 1.0 if flags[n + i] else 0.0
        s[o_unc + i] = 1.0 if flags[i] else 0.0
        s[o_speeds + i] = speeds[i]
    s[S_HAS_LAST_SPEED] = 1.0
    for j in range(6):
        s[o_wcmd + j] = wrench[j]
        s[o_wrench + j] = achieved[j]
    for g in range(k):
        s[o_bias + g] = out[2 * n + g]
    tail = 2 * n + 2 * k
    any_locked = out[tail + 3] != 0.0
    for i in range(n):
        s[o_locked + i] = 1.0 if (any_locked and locked[i]) else 0.0
    s[S_SATURATED] = out[tail]
    s[S_SCALE] = out[tail + 1]
    s[S_TAU] = out[tail + 2]
    s[S_ANY_LOCKED] = 1.0 if any_locked else 0.0
    s[S_TICKS] += 1.0
    s[S_DIRTY] = 1.0
    return OK



class CompiledTick:
    """:func:`onboard_tick` bound to one OnboardRateLoop and its allocator: the state vector and constants.

    The Python objects stay the truth between calls: :meth:`load` copies their state in,
    :meth:`store` copies a compiled tick's result back (both cheap).  The allocator's hysteresis arrays
    are not copied: they are views of the state vector, shared with the allocator.  :meth:`step` is one tick
    through it (what ``OnboardRateLoop.step`` calls first), omni_harness._segment runs many.
    """

    def __init__(self, onboard) -> None:
        from omni_allocator.allocation import AllocationResult, HysteresisArrays

        self._result_type = AllocationResult
        self.onboard = onboard
        self.allocator = onboard.allocator
        n = onboard.vehicle.rotor_count
        self.n = n
        self.k = self.allocator._kernel_groups.shape[0]
        self.groups = self.allocator._kernel_groups
        self._o = layout(n, self.k)
        self.s = np.zeros(self._o["size"])
        self.p = np.zeros(P_SIZE)
        self.b_map = np.ascontiguousarray(onboard._b, dtype=float)
        # The redistribution's pseudo-inverses by uncontrolled-rotor bit mask, copied from the rate loop's
        # cache as the Python path fills it (in numpy's layout, so np.dot makes numpy's BLAS call).
        self.pinv_table = np.zeros((1 << n, n, 6))
        self.pinv_ok = np.zeros(1 << n, dtype=np.int8)   # 0: not yet, 1: C-contiguous, 2: column-major
        self._pinv_seen: set[bytes] = set()
        m = self.groups.shape[1]
        self._scratch = (np.zeros((self.k, m)), np.zeros((self.k, m)), np.zeros(2 * n, dtype=np.bool_), np.empty(3),
                         np.empty(2 * n + 2 * self.k + 4), np.empty(n, dtype=np.bool_), np.zeros(n),
                         np.zeros(n, dtype=np.bool_), np.ones(n))
        sizes = {"last_thrust": n, "last_speed_cmd": n, "last_sign": n, "last_reversal": n, "offsets": self.k,
                 "wrench_cmd": 6, "wrench": 6, "bias": self.k, "locked": n, "open_loop": n, "speeds": n, "unc": n,
                 "out_thrust": n, "out_speed": n}
        self._slices = {name: slice(self._o[name], self._o[name] + size) for name, size in sizes.items()}
        sl = self._slices
        self._hysteresis = HysteresisArrays(self.s[sl["last_sign"]], self.s[sl["last_reversal"]],
                                            self.s[sl["offsets"]])
        self._token = None
        self._any_unc = False
        self._kernel = load()
        self.load()

    @staticmethod
    def usable(onboard) -> bool:
        """Whether :func:`onboard_tick` covers this rate loop's common ticks (else only its Python path runs)."""
        allocator = onboard.allocator
        return (load() is not None and onboard.law == "cascaded" and onboard._prelude is not None
                and onboard._w_lim > 0.0 and onboard.vehicle.rotor_count <= 12
                and getattr(allocator, "_kernel", None) is not None
                and getattr(allocator, "_kernel_groups", None) is not None
                and bool(np.all(allocator._kernel_groups >= 0)))   # the tick reads whole rows: equal-size groups

    def step(self, t: float, omega: np.ndarray, speeds: np.ndarray, dt: float):
        """One tick (float64 arrays omega (3), speeds (n)); its AllocationResult, or None: the Python path must run.

        The state is copied in only when the objects changed since this tick's last :meth:`store` (another
        path ran, prime/reset, new params: their identities tell); the command on every call.
        """
        if self.allocator._kernel is None:
            return None
        if not self._current():
            self.load()
        else:
            self.load_command()
        self.p[P_DT] = dt
        status = self._kernel(t, omega, speeds, self.s, self.p, self.rc, self.momentum, self.spin, self.ac,
                              self.groups, self.pinv_eff, self.b_eff, self.b_map, self.pinv_table, self.pinv_ok,
                              *self._scratch)
        if status != OK:
            return None
        self.store()
        return self.result()

    def _current(self) -> bool:
        """Whether the objects still hold what the last load/store put there (the rate loop's and the
        allocator's counts of their own changes, whether the allocator's arrays are still this vector's
        views, the identity of the parameter sets)."""
        token = self._token
        ob, al = self.onboard, self.allocator
        return (token is not None and ob.tick_version == token[0] and al.hysteresis_version == token[1]
                and al.hysteresis_arrays() is self._hysteresis and ob.params is token[2] and al.params is token[3]
                and ob.rate_controller._gains is token[4])

    def _remember(self) -> None:
        ob, al = self.onboard, self.allocator
        self._token = (ob.tick_version, al.hysteresis_version, ob.params, al.params, ob.rate_controller._gains)

    def result(self):
        """What the last compiled tick returned: the allocator's result, or with uncontrolled rotors the
        redistributed commands with the allocator's wrench and bias (as OnboardRateLoop._redistribute)."""
        s, o, n = self.s, self._o, self.n
        last = self.onboard.last_result
        if not self._any_unc:
            return last
        return self._result_type(s[o["out_thrust"]:o["out_thrust"] + n].copy(),
                                 s[o["out_speed"]:o["out_speed"] + n].copy(), last.wrench, last.bias,
                                 last.saturated, last.scale, last.reversal_locked, last.hysteresis_s)

    # -- sync with the Python objects --------------------------------------
    def load(self) -> None:
        """Copy the rate loop's and allocator's state into the vector (after the Python path ran)."""
        ob, al, s, o = self.onboard, self.allocator, self.s, self._o
        n = self.n
        rc = ob.rate_controller
        key = ob._prelude_key
        if key is None or key[0] is not ob.params or key[1] is not rc._gains or key[2] != rc.k:
            ob._prelude_constants = ob._make_prelude_constants()
        self.rc = ob._prelude_constants
        self.momentum = rc._momentum_map
        self.spin = ob._spin_c
        self.ac = al._kernel_constants
        self.pinv_eff = np.ascontiguousarray(al._pinv_eff)
        self.b_eff = np.ascontiguousarray(al._b_eff)
        params = ob.params
        p = self.p
        p[P_TIMEOUT] = params.command_timeout_s
        p[P_HOLD_OPEN_LOOP] = 1.0 if params.hold_open_loop_reversals else 0.0
        p[P_MARGIN] = al._drag_margin
        p[P_WEIGHT] = params.uncontrolled_tracking_weight
        p[P_CF] = ob._cf
        p[P_F_MIN] = ob._f_min
        p[P_F_MAX] = ob._f_max
        state = ob.tick_state()
        s[S_THRUST_CMD:S_THRUST_CMD + 3] = state.thrust_cmd
        s[S_OMEGA_CMD:S_OMEGA_CMD + 3] = state.omega_cmd
        s[S_CMD_TIME] = state.command_time_s
        s[S_SAFE_HOLD] = 1.0 if state.safe_hold else 0.0
        s[S_PRIMED] = 1.0 if state.primed else 0.0
        if al.hysteresis_arrays() is not self._hysteresis:
            al.share_hysteresis(self._hysteresis)   # the arrays move into s (once; again after another tick took them)
        last_t, latest_reversal, signs_known = al.hysteresis_scalars()
        s[S_LAST_T] = last_t
        s[S_LATEST_REV] = latest_reversal
        s[S_SIGNS_KNOWN] = 1.0 if signs_known else 0.0
        s[S_TICKS] = 0.0
        s[S_DIRTY] = 0.0
        s[o["last_thrust"]:o["last_thrust"] + n] = state.last_thrust
        s[o["last_speed_cmd"]:o["last_speed_cmd"] + n] = state.last_speed_cmd
        last_speed = state.last_speed
        s[S_HAS_LAST_SPEED] = 0.0 if last_speed is None else 1.0
        if last_speed is not None:
            s[o["speeds"]:o["speeds"] + n] = last_speed
        if len(ob._pinv_cache) != len(self._pinv_seen):
            for key, pinv in ob._pinv_cache.items():
                if key in self._pinv_seen:
                    continue
                self._pinv_seen.add(key)
                unc = np.frombuffer(key, dtype=np.bool_)
                if pinv is None or unc.size != n or pinv.shape != (n - unc.sum(), 6) or pinv.dtype != np.float64 \
                        or not (pinv.flags.c_contiguous or pinv.flags.f_contiguous):
                    continue
                mask = int(sum(1 << i for i in range(n) if unc[i]))
                self.pinv_table[mask, :pinv.shape[0]] = pinv
                self.pinv_ok[mask] = 1 if pinv.flags.c_contiguous else 2
        self._remember()

    def load_command(self) -> None:
        """Copy the offboard command (after OnboardRateLoop.set_command)."""
        s = self.s
        thrust_cmd, omega_cmd, command_time = self.onboard.command_state()
        s[S_THRUST_CMD:S_THRUST_CMD + 3] = thrust_cmd
        s[S_OMEGA_CMD:S_OMEGA_CMD + 3] = omega_cmd
        s[S_CMD_TIME] = command_time

    def store(self) -> None:
        """Bring the Python objects up to date with the ticks flown here (nothing if none were)."""
        s = self.s
        if s[S_DIRTY] == 0.0:
            return
        ob, al, sl = self.onboard, self.allocator, self._slices
        thrust = s[sl["last_thrust"]].copy()
        speed = s[sl["last_speed_cmd"]].copy()
        unc = (s[sl["unc"]] != 0.0).tolist()
        self._any_unc = True in unc
        # The measured speeds as OnboardRateLoop._allocate_tick keeps them: an array with uncontrolled rotors.
        speeds = s[sl["speeds"]].copy() if self._any_unc else s[sl["speeds"]].tolist()
        locked = s[sl["locked"]] != 0.0 if s[S_ANY_LOCKED] != 0.0 else al._no_locks
        result = self._result_type(thrust.copy(), speed.copy(), s[sl["wrench"]].copy(), s[sl["bias"]].copy(),
                                   s[S_SATURATED] != 0.0, float(s[S_SCALE]), locked, float(s[S_TAU]))
        ob.take_ticks(int(s[S_TICKS]), thrust, speed, speeds, unc, (s[sl["open_loop"]] != 0.0).tolist(),
                      s[sl["wrench_cmd"]].copy(), result)
        # The directions, reversal times and warm starts are already the allocator's (shared views).
        al.set_hysteresis_scalars(s[S_LAST_T], s[S_LATEST_REV], s[S_SIGNS_KNOWN] != 0.0)
        s[S_TICKS] = 0.0
        s[S_DIRTY] = 0.0
        self._remember()

_JITTED = ("onboard_tick",)


def _warm_up() -> None:
    n, k, m = 8, 2, 4
    o = layout(n, k)
    s = np.zeros(o["size"])
    groups = np.array([[0, 1, 2, 3], [4, 5, 6, 7]], dtype=np.int64)
    ac = ak.warm_constants()
    globals()["onboard_tick"](0.0, np.zeros(3), np.ones(n), s, np.zeros(P_SIZE), np.ones(ak.R_SIZE),
                              np.ones((3, n)), np.ones((3, n)), ac, groups, np.ones((n, 6)), np.ones((6, n)),
                              np.ones((6, n)), np.zeros((1 << n, n, 6)), np.zeros(1 << n, dtype=np.int8),
                              np.zeros((k, m)), np.zeros((k, m)), np.zeros(2 * n, dtype=np.bool_), np.empty(3),
                              np.empty(2 * n + 2 * k + 4), np.empty(n, dtype=np.bool_), np.zeros(n),
                              np.zeros(n, dtype=np.bool_), np.zeros(n))


# The compiled onboard_tick, or None (numba unavailable or OMNI_ALLOC_NO_NUMBA=1: LOADER.error).
LOADER = KernelLoader(globals(), _JITTED, "onboard_tick", "OMNI_ALLOC_NO_NUMBA", "onboard tick", _warm_up,
                      requires=(ak.LOADER,), depends=(ak.__file__,))
load = LOADER.load
