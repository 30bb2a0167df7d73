"""Deadline and rate monitor of a periodic onboard loop, and the OS real-time settings of a loop thread.

ROS-free.  :class:`DeadlineMonitor` is fed the wall time of every tick a loop runs on time (the
rate loop: a tick that started within half a period of its deadline; the ticks a loop runs
back to back to catch up after a stall are late, not a rate regained.  Whether each tick found
a new gyro sample is not counted: the gyro stream and the loop are two 500 Hz clocks, and where
their phases meet, jitter alone makes every other tick find none).  It keeps
the ticks of the last ``window_s`` and calls the loop DEGRADED once the rate over a full
window falls below ``min_rate_fraction`` of the nominal rate -- a rate loop that ticks at
350 of its 500 Hz is a controller whose phase margin the tuning no longer holds (the gains
of eq. 68 assume the 2 ms period), whatever its mean rate over the whole flight.  A gap
longer than the window (a stalled or stopped process) counts as a window without ticks.  It
clears only after ``recover_s`` of windows at the nominal rate again, so a loop that
alternates does not flap between the two states.  :meth:`DeadlineMonitor.check` asks the same
question between ticks (from a watchdog that runs when the loop does not).

:func:`apply_realtime` puts the calling process's threads on SCHED_FIFO at a priority and,
optionally, on given CPUs; where the OS refuses (no CAP_SYS_NICE, not Linux) it says so in
one line and the loop runs at normal priority.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass

from omni_model.params import spec, validate


@dataclass(frozen=True)
class DeadlineParams:
    """When a periodic loop counts as DEGRADED (``deadline.`` parameters of the rate loop)."""

    min_rate_fraction: float = spec("the loop is DEGRADED while its rate over the window is below this fraction "
                                    "of its nominal rate", "", 0.0, 1.0, exclusive_minimum=True, default=0.8)
    window_s: float = spec("length of the window the rate is measured over (wall time); with the default "
                           "fraction a stall of up to 0.2 s (the machine's own, seen every few seconds) is "
                           "not DEGRADED, a loop at 1/4 of its rate is within 0.27 s", "s", 0.01, 10.0,
                           default=1.0)
    recover_s: float = spec("the rate must be back above the threshold for this long before DEGRADED clears",
                            "s", 0.0, 60.0, default=2.0)
    max_command_age_s: float = spec("an offboard command (cmd/thrust) counts as on time if it arrives at most this "
                                    "long after the state it answers (its stamp, onboard clock); the loop is also "
                                    "DEGRADED while fewer than min_rate_fraction of the 50 Hz commands are on time "
                                    "over the window -- a late controller flies the vehicle as badly as a late loop",
                                    "s", 0.0, 10.0, exclusive_minimum=True, default=0.05)
    safe_hold_when_degraded: bool = spec("a loop DEGRADED by its own rate holds its safe command (the last offboard "
                                         "thrust, zero body rate) instead of flying the offboard commands on; late "
                                         "offboard commands are reported but flown", "", default=True)

    def __post_init__(self) -> None:
        validate(self, "deadline.")


@dataclass(frozen=True)
class RealtimeParams:
    """OS scheduling of a loop thread (``realtime.`` parameters of the plant and the rate loop)."""

    priority: int = spec("SCHED_FIFO priority of the node's threads in realtime mode (1-99); 0: normal "
                         "scheduling", "", 0, 99, default=0)
    cpus: str = spec("comma-separated CPU numbers to pin the node's threads to; empty: any CPU", default="")

    def __post_init__(self) -> None:
        validate(self, "realtime.")
        parse_cpus(self.cpus)


def parse_cpus(text: str) -> tuple[int, ...]:
    """``"0,1"`` -> (0, 1); a clear error naming the value otherwise."""
    out = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        if not item.isdigit():
            raise ValueError(f"realtime.cpus = {text!r}: {item!r} is not a CPU number; allowed: e.g. '1' or '0,1'")
        out.append(int(item))
    return tuple(out)


class DeadlineMonitor:
    """Rate of a loop over a sliding window of wall time; DEGRADED below a fraction of nominal."""

    def __init__(self, nominal_rate_hz: float, params: DeadlineParams | None = None) -> None:
        if not (math.isfinite(nominal_rate_hz) and nominal_rate_hz > 0.0):
            raise ValueError(f"nominal_rate_hz = {nominal_rate_hz!r}; allowed: finite > 0")
        self.nominal_rate_hz = float(nominal_rate_hz)
        self.params = params or DeadlineParams()
        self._ticks: deque[float] = deque()
        self._start: float | None = None
        self.degraded = False
        self.degraded_since: float | None = None
        self.degraded_total_s = 0.0
        self.first_degraded_at: float | None = None
        self._good_since: float | None = None
        self.rate_hz = self.nominal_rate_hz
        self.transitions = 0

    def set_params(self, params: DeadlineParams) -> None:
        self.params = params

    @property
    def threshold_hz(self) -> float:
        return self.params.min_rate_fraction * self.nominal_rate_hz

    def tick(self, now_s: float) -> bool:
        """A tick ran at wall time ``now_s`` (monotonic, s); returns whether the loop is DEGRADED."""
        if self._start is None:
            self._start = now_s
        self._ticks.append(now_s)
        return self.check(now_s)

    def check(self, now_s: float) -> bool:
        """Re-evaluate at ``now_s`` without a tick (a watchdog between ticks)."""
        window = self.params.window_s
        while self._ticks and self._ticks[0] <= now_s - window:
            self._ticks.popleft()
        if self._start is None or now_s - self._start < window:
            return self.degraded  # not a full window yet: no verdict
        # Ticks in the window (now - window, now]: the rate over it.
        self.rate_hz = len(self._ticks) / window
        low = self.rate_hz < self.threshold_hz
        if low:
            self._good_since = None
            if not self.degraded:
                self.degraded = True
                self.transitions += 1
                # Degraded since the window went bad: at least the last tick before the gap.
                self.degraded_since = now_s
                if self.first_degraded_at is None:
                    self.first_degraded_at = now_s
        elif self.degraded:
            if self._good_since is None:
                self._good_since = now_s
            if now_s - self._good_since >= self.params.recover_s:
                self.degraded_total_s += now_s - (self.degraded_since or now_s)
                self.degraded = False
                self.degraded_since = None
                self.transitions += 1
        return self.degraded

    def degraded_s(self, now_s: float) -> float:
        """Total wall time spent DEGRADED so far."""
        current = now_s - self.degraded_since if self.degraded and self.degraded_since is not None else 0.0
        return self.degraded_total_s + current

    def describe(self, what: str = "") -> str:
        return (f"DEGRADED: {what}{self.rate_hz:.0f} Hz over {self.params.window_s * 1e3:.0f} ms, below "
                f"{self.params.min_rate_fraction:g} x {self.nominal_rate_hz:g} Hz")


def apply_realtime(params: RealtimeParams, what: str) -> str:
    """Put every thread of this process on SCHED_FIFO ``params.priority`` and the CPUs asked for.

    Every thread: the middleware's receive threads deliver the inputs the loop ticks on; a loop
    at real-time priority fed by threads a busy process can starve would still miss its
    inputs.  Threads created later inherit the policy of their creator.  Returns a one-line
    note of what was done or refused (``""`` when nothing was asked).
    """
    notes = []
    tasks = _threads()
    cpus = parse_cpus(params.cpus)
    if cpus:
        try:
            for tid in tasks:
                os.sched_setaffinity(tid, cpus)
            notes.append(f"pinned to CPU {','.join(map(str, cpus))}")
        except (OSError, AttributeError) as error:
            notes.append(f"CPU affinity {params.cpus!r} refused ({error}); running on any CPU")
    if params.priority > 0:
        try:
            sched = os.sched_param(params.priority)
            for tid in tasks:
                os.sched_setscheduler(tid, os.SCHED_FIFO, sched)
            notes.append(f"SCHED_FIFO priority {params.priority}")
        except (OSError, AttributeError) as error:
            notes.append(f"SCHED_FIFO priority {params.priority} refused ({error}); normal scheduling")
    return f"{what}: {'; '.join(notes)}" if notes else ""


def normal_scheduling() -> None:
    """Every thread of this process back on SCHED_OTHER (undoes :func:`apply_realtime`'s priority)."""
    for tid in _threads():
        try:
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]
