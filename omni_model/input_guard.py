"""Hygiene of the graph's inputs: stamps against the node's clock, a staleness clock per input, plausibility.

ROS-free (STYLE item 4: clean inputs at the edge).  A node callback hands each message's stamp
(integer ns) and its clock's reading to these classes and drops what they refuse, counting it by
reason (:class:`RejectionCounter`); it never raises.

- :class:`StampGate`: one stream's stamps.  A stamp further ahead of the node's clock than a bound,
  older than the staleness bound, or not newer than the last one accepted is dropped.  One outlier
  never blocks a stream: after ``resync_count`` out-of-order messages in a row, each newer than the
  one before, the newest stamp accepted is taken to have been the outlier and the run is accepted.
- :class:`ClockGate`: ``/clock`` messages that go backwards, jump or overflow are refused.
- :class:`CommandPairer`: lockstep pairing of ``cmd/thrust`` with ``cmd/angular_velocity`` by stamp
  (both answer the same ``state/odometry`` stamp), independent of arrival order; a stamp present in
  only one stream, or twice, is dropped and counted.
- :class:`InputWatchdog`: a staleness clock per named input.
- :class:`PlausibilityGate`: positions outside the flight volume or jumping too far are rejected.
- :class:`GyroHold`: a dropped gyro sample is replaced by the last good one for a bounded number of
  ticks, then the loop must hold safe.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Generic, Iterable, TypeVar

from omni_model.params import spec, validate

NS = 1_000_000_000
INT32_MAX = 2**31 - 1

T = TypeVar("T")


@dataclass(frozen=True)
class InputGuardParams:
    """Bounds on the stamps and values a node accepts from the graph (parameters ``input.*``)."""

    max_future_s: float = spec(
        "a state or command stamp further than this ahead of the node's clock is dropped (state/odometry "
        "and the commands lead the clock by the prediction horizon, 39 ms, plus one /clock period)", "s",
        0.001, 100.0, default=0.25)
    max_sensor_lead_s: float = spec(
        "an imu, rotor/state or mocap/pose stamp (the capture time) further than this ahead of the node's clock "
        "is dropped: a capture leads the clock by one /clock period (10 ms) plus the delivery of /clock (52 ms "
        "seen at load 22 on 2 cores); an outlier accepted within this bound holds the rate loop's onboard time "
        "(which never goes back) for at most this long", "s", 0.001, 100.0, default=0.15)
    max_reference_lead_s: float = spec(
        "a reference/setpoint stamp further than this ahead of the node's clock is dropped (the trajectory "
        "publishes up to lookahead_s <= 1 s ahead)", "s", 0.001, 100.0, default=1.5)
    max_age_s: float = spec("a stamp older than this behind the node's clock is dropped (stale)", "s",
                            0.001, 100.0, default=1.0)
    resync_count: int = spec(
        "out-of-order messages in a row, each newer than the one before, after which a stream is taken to have "
        "moved back (the newest stamp accepted was the outlier) and is followed again: one future stamp costs "
        "at most this many messages minus one", "", 1, 1000, default=2)
    flight_volume_min_m: tuple[float, ...] = spec(
        "lower corner (world x, y, z) of the flight volume: a pose or odometry position outside it is rejected",
        "m", -1e6, 1e6, length=3, default=(-100.0, -100.0, -20.0))
    flight_volume_max_m: tuple[float, ...] = spec(
        "upper corner (world x, y, z) of the flight volume", "m", -1e6, 1e6, length=3, default=(100.0, 100.0, 100.0))
    max_position_jump_m: float = spec(
        "a pose or odometry position further than this, plus max_speed_m_s times the time since the last "
        "accepted one, from the last accepted one is rejected", "m", 0.0, 1e6, default=0.5)
    max_speed_m_s: float = spec("the fastest the vehicle can move (the jump bound grows with it between samples)",
                                "m/s", 0.0, 1e4, default=20.0)
    gyro_hold_ticks: int = spec(
        "a dropped or non-finite gyro sample is replaced by the last good one for at most this many ticks in a "
        "row; beyond, the rate loop holds safe (zero body-rate command, zero torque feedback)", "", 0, 10000,
        default=5)
    max_rotor_speed_ratio: float = spec(
        "a rotor/state speed beyond this multiple of the speed at f_max (eq. 79) is rejected as implausible: no "
        "motor spins its propeller that fast (the cube's battery limit is 1.16 x), an ESC reading beyond it is "
        "garbage (1e30 rad/s drove the gyroscopic term of eq. 68)", "", 1.0, 1000.0, default=2.0)
    check_frames: bool = spec("reject messages whose frame_id differs from the frame omni_ros.topics gives "
                              "their topic", "", default=True)

    def __post_init__(self) -> None:
        validate(self, "input.")
        for lo, hi in zip(self.flight_volume_min_m, self.flight_volume_max_m):
            if not lo < hi:
                raise ValueError(f"input.flight_volume_min_m {tuple(self.flight_volume_min_m)} must lie below "
                                 f"input.flight_volume_max_m {tuple(self.flight_volume_max_m)} on every axis")


class RejectionCounter:
    """Inputs dropped, by stream and reason (what a node logs and reports)."""

    def __init__(self) -> None:
        self.by_reason: Counter[str] = Counter()

    def add(self, stream: str, reason: str) -> str:
        key = f"{stream}: {reason}"
        self.by_reason[key] += 1
        return key

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def summary(self) -> str:
        return ", ".join(f"{key} x{n}" for key, n in sorted(self.by_reason.items()))


class StampGate(Generic[T]):
    """One stream's stamps: future, stale, duplicate and out-of-order ones are dropped with a reason.

    :meth:`offer` returns the items accepted now: ``[item]`` normally, ``[]`` when dropped (the reason
    in :attr:`last_reason`), or -- on a resync -- the run of out-of-order items held back, oldest first
    (:attr:`resynced` is then True: a consumer drops what it kept that is newer than the first of them).
    A clock reading of 0 or less (simulated time before the first ``/clock``) skips the clock checks.
    """

    def __init__(self, max_future_s: float, max_age_s: float | None = None, resync_count: int = 2) -> None:
        self.max_future_ns = int(round(max_future_s * NS))
        self.max_age_ns = None if max_age_s is None else int(round(max_age_s * NS))
        self.resync_count = int(resync_count)
        self.last_ns: int | None = None
        self.last_reason = ""
        self.resynced = False
        self.resyncs = 0
        self._run: list[tuple[int, T]] = []

    def configure(self, max_future_s: float, max_age_s: float | None, resync_count: int) -> None:
        self.max_future_ns = int(round(max_future_s * NS))
        self.max_age_ns = None if max_age_s is None else int(round(max_age_s * NS))
        self.resync_count = int(resync_count)

    def clock_reason(self, stamp_ns: int, now_ns: int) -> str | None:
        """Why ``stamp_ns`` is refused against the clock alone (None: it is not)."""
        if now_ns > 0:
            ahead = stamp_ns - now_ns
            if ahead > self.max_future_ns:
                return f"stamp {ahead * 1e-9:.3g} s ahead of the clock (> {self.max_future_ns * 1e-9:g} s)"
            if self.max_age_ns is not None and -ahead > self.max_age_ns:
                return f"stamp {-ahead * 1e-9:.3g} s old (> {self.max_age_ns * 1e-9:g} s)"
        return None

    def offer(self, stamp_ns: int, item: T, now_ns: int) -> list[tuple[int, T]]:
        self.resynced = False
        reason = self.clock_reason(stamp_ns, now_ns)
        if reason is not None:
            self.last_reason = reason
            return []
        last = self.last_ns
        if last is None or stamp_ns > last:
            self._run.clear()
            self.last_ns = stamp_ns
            return [(stamp_ns, item)]
        if stamp_ns == last:
            self.last_reason = "duplicate stamp"
            return []
        # Older than the newest accepted: an old message, or the newest accepted was the outlier.
        if self._run and stamp_ns <= self._run[-1][0]:
            self._run.clear()
        self._run.append((stamp_ns, item))
        if len(self._run) >= self.resync_count:
            run, self._run = self._run, []
            self.last_ns = run[-1][0]
            self.resynced = True
            self.resyncs += 1
            return run
        self.last_reason = f"out of order ({(last - stamp_ns) * 1e-9:.3g} s before the newest stamp)"
        return []


class ClockGate:
    """``/clock`` (sec, nanosec) readings: refuses overflowing, backward and jumping ones.

    The first valid reading is taken as is.  A forward step may exceed ``max_jump_s`` by
    ``max_rate`` times the wall time since the last reading accepted (a node that was stopped or
    starved missed the readings in between; a simulation runs at most ``max_rate`` times faster
    than real time).  A refused reading followed by ``resync_count`` readings in a row that go
    forward from it by no more than ``max_jump_s`` each is a clock that really moved (a restarted
    simulation, a replay looping): they are accepted.
    """

    def __init__(self, max_jump_s: float = 1.0, resync_count: int = 10, max_rate: float = 10.0) -> None:
        self.max_jump_ns = int(round(max_jump_s * NS))
        self.resync_count = resync_count
        self.max_rate = float(max_rate)
        self.last_ns: int | None = None
        self._last_wall_ns: int | None = None
        self.refused = 0
        self.last_reason = ""
        self._run_last: int | None = None
        self._run = 0

    def offer(self, sec: Any, nanosec: Any, wall_ns: int | None = None) -> int | None:
        """The reading in ns when accepted, else None (the reason in :attr:`last_reason`).

        ``wall_ns``: a monotonic wall clock reading at arrival (None: no allowance for missed readings).
        """
        try:
            sec_i, nsec_i = int(sec), int(nanosec)
        except (TypeError, ValueError, OverflowError):
            return self._refuse(f"unreadable clock {sec!r}.{nanosec!r}")
        if sec_i < 0 or sec_i > INT32_MAX or not 0 <= nsec_i < NS:
            return self._refuse(f"clock {sec_i} s {nsec_i} ns outside [0, 2^31) s, [0, 1e9) ns (overflow)")
        t = sec_i * NS + nsec_i
        last = self.last_ns
        allowed = self.max_jump_ns
        if wall_ns is not None and self._last_wall_ns is not None:
            allowed += int(self.max_rate * max(0, wall_ns - self._last_wall_ns))
        if last is None or 0 <= t - last <= allowed:
            self._accept(t, wall_ns)
            return t
        # A run of consistent readings after a refusal: the clock source itself moved.
        if self._run_last is not None and 0 <= t - self._run_last <= self.max_jump_ns:
            self._run += 1
        else:
            self._run = 1
        self._run_last = t
        if self._run >= self.resync_count:
            self._accept(t, wall_ns)
            return t
        what = "backwards" if t < last else "forward"
        return self._refuse(f"clock jumps {what} by {abs(t - last) * 1e-9:.6g} s (allowed: forward up to "
                            f"{allowed * 1e-9:g} s)", keep_run=True)

    def _accept(self, t: int, wall_ns: int | None = None) -> None:
        self.last_ns = t
        self._last_wall_ns = wall_ns
        self._run = 0
        self._run_last = None

    def _refuse(self, reason: str, keep_run: bool = False) -> None:
        if not keep_run:
            self._run = 0
            self._run_last = None
        self.refused += 1
        self.last_reason = reason
        return None


class CommandPairer:
    """Lockstep: pairs ``cmd/thrust`` and ``cmd/angular_velocity`` by stamp, in stamp order.

    Each topic delivers in order, so once both streams have reached a stamp every stamp up to it is
    decided: present in both -> one paired command (:attr:`paired`, oldest first); present in one ->
    dropped as unpaired.  A stamp at or before what was decided, or received twice, is dropped.
    The result depends on stamps only, never on how the two streams interleave.
    """

    KINDS = ("thrust", "omega")

    def __init__(self, max_pending: int = 4096) -> None:
        self.paired: list[tuple[int, Any, Any]] = []
        self._pending: dict[str, dict[int, Any]] = {k: {} for k in self.KINDS}
        self._newest: dict[str, int | None] = {k: None for k in self.KINDS}
        self._decided_ns: int | None = None
        self.max_pending = max_pending
        self.dropped: list[str] = []

    def add(self, kind: str, stamp_ns: int, value: Any) -> str | None:
        """Add one command; returns why it was dropped, or None.  Newly paired ones join :attr:`paired`."""
        if self._decided_ns is not None and stamp_ns <= self._decided_ns:
            return "late or duplicate command (stamp already paired or dropped)"
        pending = self._pending[kind]
        if stamp_ns in pending:
            return "duplicate stamp"
        if len(pending) >= self.max_pending:
            return "too many unpaired commands pending"
        pending[stamp_ns] = value
        newest = self._newest[kind]
        self._newest[kind] = stamp_ns if newest is None else max(newest, stamp_ns)
        self._decide()
        return None

    def _decide(self) -> None:
        ends = [self._newest[k] for k in self.KINDS]
        if any(e is None for e in ends):
            return
        frontier = min(ends)
        thrusts, omegas = self._pending["thrust"], self._pending["omega"]
        ready = sorted(s for s in set(thrusts) | set(omegas) if s <= frontier)
        for s in ready:
            if s in thrusts and s in omegas:
                self.paired.append((s, thrusts.pop(s), omegas.pop(s)))
            else:
                kind = "cmd/thrust" if s in thrusts else "cmd/angular_velocity"
                thrusts.pop(s, None)
                omegas.pop(s, None)
                self.dropped.append(f"{kind}: unpaired stamp {s * 1e-9:.6f} s")
        self._decided_ns = frontier if self._decided_ns is None else max(self._decided_ns, frontier)

    def take_dropped(self) -> list[str]:
        out, self.dropped = self.dropped, []
        return out


class InputWatchdog:
    """A staleness clock per input: each input's own last-accepted time, never refreshed by another."""

    def __init__(self, timeouts_s: dict[str, float]) -> None:
        self.timeouts_s = dict(timeouts_s)
        self._last: dict[str, float] = {}

    def feed(self, name: str, t_s: float) -> None:
        if name not in self.timeouts_s:
            raise KeyError(f"unknown input {name!r}; watched: {', '.join(self.timeouts_s)}")
        self._last[name] = t_s

    def last(self, name: str) -> float | None:
        return self._last.get(name)

    def stale(self, now_s: float, names: Iterable[str] | None = None) -> list[str]:
        """The inputs (of ``names``, default all) fed once and older than their timeout at ``now_s``."""
        out = []
        for name in (self.timeouts_s if names is None else names):
            last = self._last.get(name)
            if last is not None and now_s - last > self.timeouts_s[name]:
                out.append(name)
        return out

    def reason(self, now_s: float, names: Iterable[str] | None = None) -> str:
        """A sentence naming the stale inputs and their ages ('' when none is)."""
        parts = [f"{name} stale ({now_s - self._last[name]:.3f} s > {self.timeouts_s[name]:g} s)"
                 for name in self.stale(now_s, names)]
        return "; ".join(parts)


class PlausibilityGate:
    """Positions (world, m) outside the flight volume, or jumping further than the bound, are rejected.

    The jump is measured from the last accepted position: ``max_position_jump_m + max_speed_m_s * dt``.
    A run of ``resync_count`` rejected jumps that are plausible among themselves (the vehicle really
    is there, e.g. the motion-capture origin moved) is accepted.
    """

    def __init__(self, params: InputGuardParams) -> None:
        self.params = params
        self._last: tuple[float, tuple[float, float, float]] | None = None
        self._run: list[tuple[float, tuple[float, float, float]]] = []

    def _jump_bound(self, dt: float) -> float:
        return self.params.max_position_jump_m + self.params.max_speed_m_s * max(dt, 0.0)

    def check(self, t_s: float, position_m) -> str | None:
        """None when plausible (and remembered), else the reason."""
        p = tuple(float(x) for x in position_m)
        if len(p) != 3 or not all(map(math.isfinite, p)):
            return f"position {p!r} not finite"
        lo, hi = self.params.flight_volume_min_m, self.params.flight_volume_max_m
        if not all(a <= x <= b for x, a, b in zip(p, lo, hi)):
            return (f"position ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m outside the flight volume "
                    f"[{tuple(lo)}, {tuple(hi)}] m")
        if self._last is not None:
            t0, p0 = self._last
            jump = math.dist(p, p0)
            bound = self._jump_bound(t_s - t0)
            if jump > bound:
                if self._run and math.dist(p, self._run[-1][1]) <= self._jump_bound(t_s - self._run[-1][0]):
                    self._run.append((t_s, p))
                else:
                    self._run = [(t_s, p)]
                if len(self._run) < max(2, self.params.resync_count):
                    return f"position jumps {jump:.4g} m in {t_s - t0:.3g} s (> {bound:.4g} m)"
        self._run = []
        self._last = (t_s, p)
        return None


class GyroHold:
    """The gyro sample a tick uses: the measured one, or the last good one for ``max_ticks`` in a row."""

    def __init__(self, max_ticks: int) -> None:
        self.max_ticks = int(max_ticks)
        self.last_good = None
        self.dropped_in_a_row = 0

    def sample(self, omega) -> tuple[Any, str]:
        """(the rate to use or None, '' or why the loop must hold safe)."""
        if omega is not None and all(math.isfinite(float(w)) for w in omega):
            self.last_good = omega
            self.dropped_in_a_row = 0
            return omega, ""
        self.dropped_in_a_row += 1
        if self.last_good is not None and self.dropped_in_a_row <= self.max_ticks:
            return self.last_good, ""
        return None, (f"imu: {self.dropped_in_a_row} gyro samples dropped in a row (> {self.max_ticks} held); "
                      "no rate feedback")
