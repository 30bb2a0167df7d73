"""Lockstep (simulation-time) placement of offboard setpoints on the flight computer, as a pure core.

In sim, ``fc_endpoint --lockstep`` advances the vehicle's time only as fast as the offboard graph
answers, like the topics graph's plant node (omni_sim/node.py): the offboard tick ``j`` runs at
``t_j = j * period_s`` on the poses captured up to ``t_j - mocap_delay`` and its command acts on board
from ``t_j + command_delay_s`` -- the paper's 39 ms from pose capture to command on board (10 ms mocap
+ 29 ms link, seed 000 §VI; omni_harness.runner splits ``latency_s`` the same way).  Before running a
rate-loop tick at ``t`` the endpoint therefore needs the SET_ATTITUDE_TARGET of every offboard tick
with ``t_j + command_delay_s <= t``.

Which tick a frame answers: the bridge (``mavlink.setpoint_time: stamp``) writes the command's stamp
into ``time_boot_ms``; the stamp is the ``state/odometry`` stamp the command answers, i.e. ``t_j`` plus
the observer's prediction horizon, which link mode sets to ``command_delay_s``.  So
``j = round((time_boot_ms / 1000 - command_delay_s) / period_s)`` (exact when horizon = delay; a
horizon within half a period of the delay still places the frame right).

Lost frames never deadlock: a missing tick is given up once a frame of a later tick has arrived and
``reorder_wait_s`` of wall time has passed (the link keeps order, so the missing one was lost; the short
wait covers a pair the bridge completed late), or after ``wait_timeout_s`` of wall time without one (the
bridge's 50 Hz keep-alive resends its latest command, so a lone lost frame usually comes again first);
both are counted.  Ticks before the first placed frame (the bridge was not streaming yet) are
skipped without waiting, and so is every missing tick while ``strict`` is off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from omni_model.params import spec, validate


@dataclass(frozen=True)
class LockstepParams:
    """Offboard period, on-board command delay and the wall-time give-up of a lockstep flight computer."""

    period_s: float = spec("offboard tick period (50 Hz, seed 000 §VI)", "s", 0.001, 1.0, default=0.02)
    command_delay_s: float = spec("offboard tick to command on board (the paper's 39 ms minus the 10 ms mocap "
                                  "delay)", "s", 0.0, 1.0, default=0.029)
    wait_timeout_s: float = spec("wall time to wait for a tick's setpoint before giving it up when no later one "
                                 "has come (lost frame and its keep-alive resends; a stalled process on a loaded "
                                 "machine must not count as loss)", "s", 0.01, 60.0, default=2.0)
    reorder_wait_s: float = spec("wall time a later tick's frame may precede a missing one before that one counts "
                                 "as lost (the bridge sends pairs as they complete)", "s", 0.0, 10.0, default=0.1)
    max_ahead_ticks: int = spec("frames placed further ahead than this are refused (not a stamp-mode bridge)", "",
                                1, 10**7, default=3000)

    def __post_init__(self) -> None:
        validate(self, "lockstep: ")


class SetpointSchedule:
    """Holds setpoint frames by the offboard tick they answer and releases them when they act."""

    def __init__(self, params: LockstepParams | None = None) -> None:
        self.params = params or LockstepParams()
        self.next_tick = 0  # the first tick not applied or given up yet
        self._pending: dict[int, Any] = {}
        self._waiting_since: float | None = None  # wall time the current wait began
        self.counters = {"placed": 0, "applied": 0, "duplicates": 0, "late": 0, "refused": 0,
                         "lost_seen": 0, "lost_timeout": 0, "before_stream": 0, "skipped": 0}
        self.first_placed: int | None = None  # the first tick a frame was placed for (the stream's start)
        self.wait_wall_s = 0.0  # total wall time spent waiting for setpoints

    # -- placing ------------------------------------------------------------------------------
    def tick_of(self, time_boot_ms: int) -> int:
        p = self.params
        return int(math.floor((time_boot_ms * 1e-3 - p.command_delay_s) / p.period_s + 0.5))

    def acts_at(self, tick: int) -> float:
        """Simulation time from which the command of ``tick`` acts on board."""
        return tick * self.params.period_s + self.params.command_delay_s

    def offer(self, msg: Any) -> bool:
        """A SET_ATTITUDE_TARGET from the link; False if it is a duplicate, too late or unplaceable."""
        j = self.tick_of(int(msg.time_boot_ms))
        if j < self.next_tick:
            # A keep-alive resend of an applied command, or one that came after it was given up.
            self.counters["duplicates" if j >= self.next_tick - 1 else "late"] += 1
            if self.first_placed is None:
                # The stream has begun but the graph runs behind the vehicle's clock (before arming it
                # follows the wall clock; a loaded machine): wait for the ticks from here on, so the
                # graph catches up instead of every frame arriving late.
                self.first_placed = self.next_tick
            return False
        if j in self._pending:
            self.counters["duplicates"] += 1
            return False
        if j - self.next_tick > self.params.max_ahead_ticks:
            self.counters["refused"] += 1
            return False
        self._pending[j] = msg
        self.counters["placed"] += 1
        if self.first_placed is None:
            self.first_placed = j
        return True

    # -- releasing ----------------------------------------------------------------------------
    def due(self, t: float) -> int:
        """Number of ticks whose command acts by simulation time ``t`` (ticks 0 .. due-1)."""
        p = self.params
        if t + 1e-9 < p.command_delay_s:
            return 0
        return int(math.floor((t - p.command_delay_s) / p.period_s + 1e-9)) + 1

    def release(self, t: float, wall_s: float, strict: bool) -> tuple[list[Any], int | None]:
        """Frames to apply before the rate-loop tick at ``t`` (in tick order) and the tick still awaited.

        ``(frames, None)``: the tick may run.  ``(frames, j)``: apply ``frames``, then wait (poll the
        link) for tick ``j`` and call again -- the same ``t``, with the new wall time.
        """
        out: list[Any] = []
        due = self.due(t)
        while self.next_tick < due:
            j = self.next_tick
            msg = self._pending.pop(j, None)
            if msg is not None:
                out.append(msg)
                self.counters["applied"] += 1
            elif self.first_placed is None or j < self.first_placed:
                self.counters["before_stream"] += 1  # the bridge was not streaming yet
            elif not strict:
                self.counters["skipped"] += 1
            else:
                if self._waiting_since is None:
                    self._waiting_since = float(wall_s)
                waited = wall_s - self._waiting_since
                if any(k > j for k in self._pending):
                    # A later tick's frame is here: this one was lost on the link (which keeps order) --
                    # unless the bridge paired it late (DDS delivered one of its two commands late).
                    if waited < self.params.reorder_wait_s:
                        return out, j
                    self.counters["lost_seen"] += 1
                elif waited < self.params.wait_timeout_s:
                    return out, j
                else:
                    self.counters["lost_timeout"] += 1
            self._end_wait(wall_s)
            self.next_tick += 1
        self._end_wait(wall_s)
        return out, None

    def waited_s(self, wall_s: float) -> float:
        """Wall time the current wait has lasted (0 when not waiting)."""
        return 0.0 if self._waiting_since is None else max(0.0, wall_s - self._waiting_since)

    def _end_wait(self, wall_s: float) -> None:
        if self._waiting_since is not None:
            self.wait_wall_s += max(0.0, wall_s - self._waiting_since)
            self._waiting_since = None

    @property
    def pending(self) -> int:
        return len(self._pending)

    @property
    def lost(self) -> int:
        return self.counters["lost_seen"] + self.counters["lost_timeout"]
