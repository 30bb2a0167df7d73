"""The onboard part of the ROS-free loop between two Python-level events, compiled (omni_harness.runner).

Between two events that need Python -- a mocap capture (5 ms), an offboard step (20 ms), a
record sample (10 ms), a command reaching the vehicle -- the loop only runs the onboard side:
at 500 Hz the gyro and :class:`omni_allocator.rate.OnboardRateLoop`'s tick, at 1 kHz the plant.
:func:`run_segment` does all of those ticks in one compiled call:

* the gyro of :class:`omni_sim.sensors.Gyro` (bias, noise, quantisation), its standard normals
  read from the run's :class:`~omni_sim.sensors.BufferedNormals` block at the shared index, so
  the noise stream is the one the Python sensors would have drawn, in the same order;
* :func:`omni_allocator._tick.onboard_tick`, the rate loop's tick with the very kernels the
  Python path calls (rate prelude, allocator groups kernel) and the glue between them;
* ``omni_sim._kernels.plant_step`` over the same steps the Python loop takes (``next_event``);
* the rate loop's record row.

A tick :func:`onboard_tick` does not cover returns BAIL before it changes anything: the
segment stops there with the gyro reading made, :class:`OnboardSegment` brings the Python
objects up to date, the runner flies that tick with ``OnboardRateLoop.step`` and the segment
resumes.  So the simulation keeps flying the code the rate_loop node runs, and both paths give
the same floats (tests/closed_loop/test_segment.py compares whole runs).
"""

from __future__ import annotations

import math

import numpy as np

from omni_allocator import _kernels as ak
from omni_allocator import _tick
from omni_model.jit import KernelLoader
from omni_sim import _kernels as pk

# slots of the segment's own small vector ``q``
Q_I_RATE, Q_NORMAL, Q_SATURATED, Q_STATUS, Q_OMEGA, Q_POSES = 0, 1, 2, 3, 4, 7
Q_SIZE = 8

# mocap constants ``mc``: captured here, period in ticks, position and attitude noise std dev, also at the
# first tick of a segment (a positive delay: no pose captured at an event tick reaches the offboard step there)
M_USE, M_DIV, M_POS_NOISE, M_ATT_NOISE, M_FIRST, M_SIZE = 0, 1, 2, 3, 4, 5

# gyro constants ``gc``: in use, bias (3), noise std dev, quantisation step
G_USE, G_BIAS, G_NOISE, G_STEP, G_SIZE = 0, 1, 4, 5, 6

# how a segment ended
END, DONE, BAIL, PLANT_BAD = 0, 1, 2, 3


def record_layout(n: int, k: int) -> dict[str, tuple[int, int]]:
    """Columns (start, stop) of the rate loop's record row: the runner's ``rate_*`` signals."""
    cols = {}
    at = 0
    for name, size in (("t", 1), ("rotor_speed_cmd", n), ("rotor_thrust_cmd", n), ("rotor_speed", n),
                       ("wrench_cmd", 6), ("wrench_alloc", 6), ("bias", max(1, k)), ("saturated", 1),
                       ("reversal_locked", n), ("hysteresis_s", 1)):
        cols[name] = (at, at + size)
        at += size
    cols["width"] = (at, at)
    return cols


def mocap_capture(t, y, mc, normals, q, poses):  # pragma: no cover (compiled)
    """MocapSensor.measure of the pose in ``y`` at ``t`` into row ``q[Q_POSES]`` of ``poses`` (t, p, q).

    The same floats as the Python sensor: position noise, then the attitude noise q (x) exp(r) with
    r in the body frame, then the normalisation; its normals from the shared block, in order.
    """
    px = y[0]
    py = y[1]
    pz = y[2]
    q0 = y[6]
    q1 = y[7]
    q2 = y[8]
    q3 = y[9]
    sp = mc[M_POS_NOISE]
    sa = mc[M_ATT_NOISE]
    if sp > 0.0 or sa > 0.0:
        j = int(q[Q_NORMAL])
        q[Q_NORMAL] = j + (6 if sp > 0.0 and sa > 0.0 else 3)
        if sp > 0.0:
            px += sp * normals[j]
            py += sp * normals[j + 1]
            pz += sp * normals[j + 2]
            j += 3
        if sa > 0.0:
            rx = sa * normals[j]
            ry = sa * normals[j + 1]
            rz = sa * normals[j + 2]
            angle = math.sqrt(rx * rx + ry * ry + rz * rz)
            if angle < 1e-12:
                e0 = 1.0
                e1 = 0.5 * rx
                e2 = 0.5 * ry
                e3 = 0.5 * rz
            else:
                kk = math.sin(0.5 * angle) / angle
                e0 = math.cos(0.5 * angle)
                e1 = kk * rx
                e2 = kk * ry
                e3 = kk * rz
            a0 = q0 * e0 - q1 * e1 - q2 * e2 - q3 * e3
            a1 = q0 * e1 + q1 * e0 + q2 * e3 - q3 * e2
            a2 = q0 * e2 - q1 * e3 + q2 * e0 + q3 * e1
            a3 = q0 * e3 + q1 * e2 - q2 * e1 + q3 * e0
            q0 = a0
            q1 = a1
            q2 = a2
            q3 = a3
    k = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    i = int(q[Q_POSES])
    poses[i, 0] = t
    poses[i, 1] = px
    poses[i, 2] = py
    poses[i, 3] = pz
    poses[i, 4] = q0 * k
    poses[i, 5] = q1 * k
    poses[i, 6] = q2 * k
    poses[i, 7] = q3 * k
    q[Q_POSES] = i + 1


def run_segment(tick, end, n_ticks, skip_rate, div_rate, next_event, base_dt, y, ol, cmd, pc, cols, pspin, model,
                rows, gc, mc, normals, poses, rec, q, s, p, rc, momentum, spin, ac, groups, pinv_eff,
                b_eff, b_map, pinv_table, pinv_ok):  # pragma: no cover (compiled)
    """Fly the onboard side from ``tick`` until the event tick ``end`` (or the end of the run); returns the tick.

    ``skip_rate``: the rate tick at ``tick`` was already flown (by the Python path after a BAIL).
    Mocap captures (``mc``) are taken here into ``poses`` at the ticks after ``tick``, and at ``tick``
    too with ``mc[M_FIRST]`` (else the caller takes that one, before its offboard step).
    ``q[Q_STATUS]`` says how it ended: END (reached ``end``), DONE (the run's last tick), BAIL (the rate
    tick at the returned tick needs the Python path; its gyro reading is in ``q[Q_OMEGA:]``), PLANT_BAD
    (the plant refused the command: the Python plant raises the error).
    """
    n = cmd.shape[0]
    k = groups.shape[0]
    m = groups.shape[1]
    o_speed = 13
    o_energy = 13 + 3 * n + rows * n
    o = S_OFFSETS(n, k)
    o_thrust, o_speed_cmd, o_wcmd, o_wrench, o_bias, o_locked = o[0], o[1], o[2], o[3], o[4], o[5]
    c_t = 0
    c_speed_cmd = 1
    c_thrust = c_speed_cmd + n
    c_speed = c_thrust + n
    c_wcmd = c_speed + n
    c_wrench = c_wcmd + 6
    c_bias = c_wrench + 6
    c_sat = c_bias + (k if k > 0 else 1)
    c_locked = c_sat + 1
    c_hyst = c_locked + n
    cycle = next_event.shape[0]
    lock_sign = np.zeros((k, m))
    lock_rev = np.zeros((k, m))
    flags = np.zeros(2 * n, dtype=np.bool_)
    torque = np.empty(3)
    out = np.empty(2 * n + 2 * k + 4)
    locked = np.empty(n, dtype=np.bool_)
    zeros_n = np.zeros(n)
    weights = np.ones(n)
    no_hard = np.zeros(n, dtype=np.bool_)
    omega = np.empty(3)
    use_gyro = gc[G_USE] != 0.0
    noise = gc[G_NOISE]
    step_q = gc[G_STEP]
    use_mocap = mc[M_USE] != 0.0
    div_mocap = int(mc[M_DIV]) if use_mocap else 1
    first = not (mc[M_FIRST] != 0.0 and not skip_rate)   # a resumed tick had its capture before the BAIL
    while True:
        if use_mocap and not first and tick % div_mocap == 0:
            mocap_capture(tick * base_dt, y, mc, normals, q, poses)
        first = False
        if tick % div_rate == 0 and not skip_rate:
            # Gyro.measure: (omega + bias) + noise z, quantised (np.round: half to even)
            if use_gyro:
                j0 = int(q[Q_NORMAL])
                for j in range(3):
                    r = y[10 + j] + gc[G_BIAS + j]
                    if noise > 0.0:
                        r += noise * normals[j0 + j]
                    if step_q > 0.0:
                        r = np.rint(r / step_q) * step_q
                    omega[j] = r
                if noise > 0.0:
                    q[Q_NORMAL] = j0 + 3
            else:
                for j in range(3):
                    omega[j] = y[10 + j]
            t = tick * base_dt
            status = _tick.onboard_tick(t, omega, y[o_speed:o_speed + n], s, p, rc, momentum, spin, ac, groups,
                                        pinv_eff, b_eff, b_map, pinv_table, pinv_ok, lock_sign, lock_rev, flags,
                                        torque, out, locked, zeros_n, no_hard, weights)
            if status != _tick.OK:
                for j in range(3):
                    q[Q_OMEGA + j] = omega[j]
                q[Q_STATUS] = BAIL
                return tick
            i = int(q[Q_I_RATE])
            rec[i, c_t] = t
            for r_ in range(n):
                cmd[r_] = s[o_speed_cmd + r_]
                rec[i, c_speed_cmd + r_] = s[o_speed_cmd + r_]
                rec[i, c_thrust + r_] = s[o_thrust + r_]
                rec[i, c_speed + r_] = y[o_speed + r_]
                rec[i, c_locked + r_] = s[o_locked + r_]
            for j in range(6):
                rec[i, c_wcmd + j] = s[o_wcmd + j]
                rec[i, c_wrench + j] = s[o_wrench + j]
            for g in range(k):
                rec[i, c_bias + g] = s[o_bias + g]
            rec[i, c_sat] = s[_tick.S_SATURATED]
            rec[i, c_hyst] = s[_tick.S_TAU]
            q[Q_I_RATE] = i + 1
            if s[_tick.S_SATURATED] != 0.0:
                q[Q_SATURATED] = 1.0
        skip_rate = False
        if tick == n_ticks:
            q[Q_STATUS] = DONE
            return tick
        steps = next_event[tick % cycle]
        status = pk.plant_step(y, ol, cmd, pc, cols, pspin, model, rows, steps * base_dt, y[o_energy], y, ol)
        if status != pk.OK:
            q[Q_STATUS] = PLANT_BAD
            return tick
        tick += steps
        if tick > n_ticks:
            q[Q_STATUS] = DONE
            return tick
        if tick >= end:
            q[Q_STATUS] = END
            return tick


def S_OFFSETS(n, k):  # pragma: no cover (compiled)
    """Offsets in the onboard state vector (as omni_allocator._tick.layout) of the blocks the segment reads:
    the tick's thrust and speed commands, wrench command, achieved wrench, biases, locks."""
    o_off = _tick.S_SCALARS + 4 * n
    o_wcmd = o_off + k
    o_wrench = o_wcmd + 6
    o_bias = o_wrench + 6
    o_locked = o_bias + k
    o_out_thrust = o_locked + 4 * n
    o_out_speed = o_out_thrust + n
    return o_out_thrust, o_out_speed, o_wcmd, o_wrench, o_bias, o_locked


_JITTED = ("S_OFFSETS", "mocap_capture", "run_segment")
def _warm_up() -> None:
    """One run of the dummy 8-rotor problem (compiles, or loads the cache)."""
    n, k, rows = 8, 2, 3
    size = pk.layout(n, rows)["size"]
    y = np.zeros(size)
    y[6] = 1.0
    c = np.zeros(pk.C_SIZE)
    c[pk.C_H_MAX] = 1e-3
    c[pk.C_CF] = 1e-6
    s = np.zeros(_tick.layout(n, k)["size"])
    width = record_layout(n, k)["width"][0]
    globals()["run_segment"](0, 2, 2, False, 2, np.array([2, 1], dtype=np.int64), 1e-3, y, np.zeros(n, np.bool_),
                             np.zeros(n), c, np.zeros((n, 6)), np.zeros((n, 3)), pk.MODEL_MOTOR, rows,
                             np.zeros(G_SIZE), np.array([1.0, 1.0, 1e-3, 1e-3, 1.0]), np.zeros(64), np.zeros((4, 8)),
                             np.zeros((4, width)), np.zeros(Q_SIZE), s,
                             np.zeros(_tick.P_SIZE), np.ones(_kernels_r_size()), np.ones((3, n)), np.ones((3, n)),
                             np.array([0.1, 10.0, 0.075, 1.9, 0.75, 0.95, 9.9, 19.6, 1.0, 0.0, 1.0]),
                             np.array([[0, 1, 2, 3], [4, 5, 6, 7]], dtype=np.int64), np.ones((n, 6)),
                             np.ones((6, n)), np.ones((6, n)), np.zeros((1 << n, n, 6)),
                             np.zeros(1 << n, dtype=np.int8))


def _kernels_r_size() -> int:
    return ak.R_SIZE


class OnboardSegment:
    """The compiled onboard side of one run: state vectors shared with the Python objects.

    ``plant`` (a Plant with its kernel), ``onboard`` (an OnboardRateLoop, cascaded law, compiled
    prelude), its allocator (compiled groups kernel), ``gyro`` (or None: the true rate), ``normals``
    (the BufferedNormals the sensors draw from, or None).  :meth:`usable` says whether a run can use it.
    The Python objects are the truth whenever the runner touches them: :meth:`store` before and
    :meth:`load` after (both cheap when nothing changed).
    """

    def __init__(self, plant, onboard, gyro, normals, state, rotor_cmd, n_rate: int, div_rate: int,
                 next_event, base_dt: float, n_ticks: int, mocap=None, div_mocap: int = 1) -> None:
        self.plant = plant
        self.onboard = onboard
        self.allocator = onboard.allocator
        self.gyro = gyro
        self.normals = normals
        n = plant.rotor_count
        self.n = n
        self.k = self.allocator._kernel_groups.shape[0]
        self.q = np.zeros(Q_SIZE)
        self.cols = record_layout(n, self.k)
        self.rec = np.zeros((n_rate, self.cols["width"][0]))
        y, ol = plant._pack(state if plant._own_buffers(state) is not None else plant._complete(state))
        self.y = np.array(y, dtype=float)
        self.y[plant._ko["energy"]] = float(state.energy_J)
        self.ol = np.array(ol, dtype=np.bool_)
        self.state = plant._unpack(self.y, self.ol, state.time_s)   # views of y: current between calls
        self.cmd = np.array(rotor_cmd, dtype=float)
        gc = np.zeros(G_SIZE)
        if gyro is not None:
            gc[G_USE] = 1.0
            gc[G_BIAS:G_BIAS + 3] = gyro._bias
            gc[G_NOISE] = gyro._noise
            gc[G_STEP] = gyro._resolution
        self.gc = gc
        # Mocap captured here (MocapSensor.measure; the runner delivers them): without dropouts only.
        mc = np.zeros(M_SIZE)
        if mocap is not None:
            mc[M_USE] = 1.0
            mc[M_DIV] = div_mocap
            mc[M_POS_NOISE] = mocap.params.position_noise_m
            mc[M_ATT_NOISE] = mocap.params.attitude_noise_rad
            # A pose captured at an event tick cannot reach that tick's offboard step when delayed: the
            # segment takes it too (after the offboard step, which draws no noise: the same stream).
            mc[M_FIRST] = 1.0 if mocap.params.delay_s > 1e-9 else 0.0
        self.mc = mc
        self.mocap = mocap
        self.div_mocap = int(div_mocap)
        self.poses = np.zeros((n_ticks // self.div_mocap + 2 if mocap is not None else 1, 8))
        self._delivered = 0
        self.next_event = np.asarray(next_event, dtype=np.int64)
        self.div_rate = int(div_rate)
        self.base_dt = float(base_dt)
        self.n_ticks = int(n_ticks)
        self.rate_dt = div_rate * base_dt
        self.tick = onboard._compiled_tick if getattr(onboard, "_compiled_tick", None) is not None \
            else _tick.CompiledTick(onboard)
        self._kernel = load()
        self.load()

    @property
    def captures_at_events(self) -> bool:
        """Whether the runner takes the mocap captures at its event ticks (:meth:`capture`; zero delay only)."""
        return self.mocap is not None and self.mc[M_FIRST] == 0.0

    def capture(self, t: float) -> None:
        """The mocap capture at an event tick ``t`` (before its offboard step), with the Python sensor."""
        sample = self.mocap.measure(t, self.state.position_m, self.state.quaternion)
        i = int(self.q[Q_POSES])
        row = self.poses[i]
        row[0] = sample.capture_time_s
        row[1:4] = sample.position_m
        row[4:8] = sample.quaternion
        self.q[Q_POSES] = i + 1

    def deliver_rows(self, t: float) -> np.ndarray:
        """As :meth:`deliver`, the rows (t, p, q) of the poses delivered by ``t`` as one (k, 8) array."""
        delay = self.mocap.params.delay_s
        poses = self.poses
        i = start = self._delivered
        count = int(self.q[Q_POSES])
        while i < count and poses[i, 0] + delay <= t + 1e-9:
            i += 1
        self._delivered = i
        return poses[start:i]

    def deliver(self, t: float):
        """The captured poses (t, p, q) delivered by ``t`` (capture + delay_s <= t, as MocapSensor.poll), in order."""
        delay = self.mocap.params.delay_s
        poses = self.poses
        i = self._delivered
        count = int(self.q[Q_POSES])
        while i < count and poses[i, 0] + delay <= t + 1e-9:
            row = poses[i]
            yield row[0], row[1:4], row[4:8]
            i += 1
            self._delivered = i

    @staticmethod
    def usable(plant, onboard) -> bool:
        """Whether the compiled segment flies this plant and rate loop (else the Python path does)."""
        return (load() is not None and type(plant).__name__ == "Plant" and plant._kernel is not None
                and _tick.CompiledTick.usable(onboard))

    # -- sync with the Python objects (omni_allocator._tick.CompiledTick) --
    def load(self) -> None:
        """Copy the rate loop's and allocator's state in (after the Python path ran)."""
        self.tick.load()
        self.tick.p[_tick.P_DT] = self.rate_dt

    def load_command(self) -> None:
        """Copy the offboard command in (after OnboardRateLoop.set_command)."""
        self.tick.load_command()

    def store(self) -> None:
        """Bring the Python objects up to date with the ticks flown here (nothing if none were)."""
        self.tick.store()

    # -- flying --------------------------------------------------------------
    def run(self, tick: int, end: int, skip_rate: bool) -> tuple[int, int]:
        """Fly from ``tick`` to the event tick ``end``; returns (tick reached, END/DONE/BAIL/PLANT_BAD)."""
        q = self.q
        tk = self.tick
        normals = self.normals
        if normals is not None:
            normals.reserve(3 * ((end - tick) // self.div_rate + 1) + 6 * ((end - tick) // self.div_mocap + 1))
            q[Q_NORMAL] = normals._next
            buffer = normals._buffer
        else:
            buffer = _NO_NORMALS
        reached = self._kernel(tick, end, self.n_ticks, skip_rate, self.div_rate, self.next_event, self.base_dt,
                               self.y, self.ol, self.cmd, self.plant._kc, self.plant._kcols, self.plant._kspin,
                               self.plant._kmodel, self.plant._history_rows, self.gc, self.mc, buffer, self.poses,
                               self.rec, q, tk.s, tk.p, tk.rc, tk.momentum, tk.spin, tk.ac, tk.groups, tk.pinv_eff,
                               tk.b_eff, tk.b_map, tk.pinv_table, tk.pinv_ok)
        if normals is not None:
            normals._next = int(q[Q_NORMAL])
        return reached, int(q[Q_STATUS])

    def gyro_reading(self) -> np.ndarray:
        """The gyro reading of the tick a BAIL stopped at."""
        return self.q[Q_OMEGA:Q_OMEGA + 3].copy()

    def take_saturated(self) -> bool:
        """Whether a tick flown here saturated since the last call (the offboard's saturation feedback)."""
        value = self.q[Q_SATURATED] != 0.0
        self.q[Q_SATURATED] = 0.0
        return bool(value)

    def next_row(self) -> int:
        """Index of the record row for a tick the Python path flies (reserved)."""
        i = int(self.q[Q_I_RATE])
        self.q[Q_I_RATE] = i + 1
        return i

    def rows(self) -> int:
        """Record rows written so far."""
        return int(self.q[Q_I_RATE])

    def final_state(self, time_s: float):
        """A copy of the plant state (a PlantState of its own buffers)."""
        return self.plant._unpack(self.y.copy(), self.ol.copy(), time_s)


def write_record_row(rec: np.ndarray, cols: dict, i: int, t: float, result, wrench_cmd, speeds) -> None:
    """Row ``i`` of the rate loop's record for a tick the Python path flew (as the kernel writes it)."""
    row = rec[i]
    c = cols
    row[0] = t
    row[slice(*c["rotor_speed_cmd"])] = result.rotor_speed
    row[slice(*c["rotor_thrust_cmd"])] = result.rotor_thrust
    row[slice(*c["rotor_speed"])] = speeds
    row[slice(*c["wrench_cmd"])] = wrench_cmd
    row[slice(*c["wrench_alloc"])] = result.wrench
    if len(result.bias):
        row[slice(*c["bias"])] = result.bias
    row[c["saturated"][0]] = 1.0 if result.saturated else 0.0
    row[slice(*c["reversal_locked"])] = result.reversal_locked
    row[c["hysteresis_s"][0]] = result.hysteresis_s


_NO_NORMALS = np.zeros(1)


# The compiled run_segment, or None (numba missing, OMNI_SIM_NO_SEGMENT or OMNI_SIM_NO_NUMBA set, or the
# plant or tick kernels it calls not compiled: LOADER.error says why).  Its cache entry is stamped with
# the callees' sources too (omni_model.jit: depends).
LOADER = KernelLoader(globals(), _JITTED, "run_segment", ("OMNI_SIM_NO_SEGMENT", "OMNI_SIM_NO_NUMBA"),
                      "onboard segment", _warm_up, requires=(pk.LOADER, _tick.LOADER),
                      depends=(pk.__file__, _tick.__file__, ak.__file__))
load = LOADER.load
