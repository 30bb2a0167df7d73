"""Lockstep over the link, the pure parts: the bridge's stamp mode and the FC's setpoint schedule.

The schedule must (1) place each SET_ATTITUDE_TARGET on the offboard tick it answers from its
time_boot_ms, (2) release it exactly when the paper's latency says (tick + 29 ms = 39 ms - 10 ms
mocap), (3) make the endpoint wait for a missing one, and (4) never deadlock on a lost frame.
"""

import numpy as np
import pytest

from omni_mavlink import dialect
from omni_mavlink.bridge import BridgeParams, OffboardBridge
from omni_mavlink.lockstep import LockstepParams, SetpointSchedule
from omni_model.params import ParameterError

MOD = dialect.load()


class _Frame:
    def __init__(self, ms: int) -> None:
        self.time_boot_ms = ms


def _stamp_ms(j: int, horizon_s: float = 0.029) -> int:
    """time_boot_ms a stamp-mode bridge sends for tick j (stamp = t_j + the observer's horizon)."""
    return int(round((j * 0.02 + horizon_s) * 1000))


def test_each_frame_acts_on_board_29_ms_after_its_offboard_tick():
    s = SetpointSchedule(LockstepParams(command_delay_s=0.029))
    frames = [_Frame(_stamp_ms(j)) for j in range(5)]
    for f in frames:
        assert s.offer(f)
    assert [s.tick_of(f.time_boot_ms) for f in frames] == [0, 1, 2, 3, 4]
    # Rate-loop ticks every 2 ms: tick j's frame is released at the first tick at or after j*20 + 29 ms.
    released = {}
    for k in range(60):
        out, awaited = s.release(k * 0.002, 0.0, strict=True)
        assert awaited is None
        for f in out:
            released[s.tick_of(f.time_boot_ms)] = round(k * 0.002, 6)
    assert released == {0: 0.030, 1: 0.050, 2: 0.070, 3: 0.090, 4: 0.110}
    assert s.counters["applied"] == 5 and s.lost == 0


def test_a_horizon_off_by_less_than_half_a_period_is_still_placed_right():
    s = SetpointSchedule(LockstepParams(command_delay_s=0.029))
    assert [s.tick_of(_stamp_ms(j, horizon_s=0.034)) for j in range(3)] == [0, 1, 2]
    assert [s.tick_of(_stamp_ms(j, horizon_s=0.020)) for j in range(3)] == [0, 1, 2]


def test_missing_setpoint_is_awaited_then_given_up_after_the_wall_timeout():
    s = SetpointSchedule(LockstepParams(command_delay_s=0.029, wait_timeout_s=0.5))  # (default 2 s)
    s.offer(_Frame(_stamp_ms(0)))
    out, awaited = s.release(0.030, 10.0, strict=True)
    assert len(out) == 1 and awaited is None
    # Tick 1 acts from 49 ms: at 50 ms the FC must wait for it.
    assert s.release(0.050, 10.0, strict=True) == ([], 1)
    assert s.release(0.050, 10.3, strict=True) == ([], 1)  # still within 0.5 s of wall time
    assert s.waited_s(10.3) == pytest.approx(0.3)
    # It arrives: released at once, the wait ends.
    f1 = _Frame(_stamp_ms(1))
    assert s.offer(f1)
    assert s.release(0.050, 10.35, strict=True) == ([f1], None)
    # Tick 2 never comes: given up after 0.5 s of wall time, counted, and time goes on.
    assert s.release(0.070, 20.0, strict=True) == ([], 2)
    assert s.release(0.070, 20.6, strict=True) == ([], None)
    assert s.counters["lost_timeout"] == 1 and s.next_tick == 3
    assert s.wait_wall_s == pytest.approx(0.35 + 0.6)
    assert not s.offer(_Frame(_stamp_ms(2)))  # arriving after it was given up: refused (late)


def test_a_later_frame_shows_the_missing_one_was_lost_after_a_short_wait():
    s = SetpointSchedule(LockstepParams(reorder_wait_s=0.1, wait_timeout_s=2.0))
    s.offer(_Frame(_stamp_ms(0)))
    s.offer(_Frame(_stamp_ms(2)))  # tick 1 lost on the link (order is kept), or paired late by the bridge
    s.release(0.030, 0.0, strict=True)
    assert s.release(0.050, 0.0, strict=True) == ([], 1)
    assert s.release(0.050, 0.05, strict=True) == ([], 1)  # it may still come (bridge reordering)
    assert s.release(0.050, 0.1, strict=True) == ([], None)  # not the 2 s timeout
    assert s.counters["lost_seen"] == 1 and s.counters["lost_timeout"] == 0


def test_a_late_paired_frame_within_the_reorder_wait_is_still_applied_in_order():
    s = SetpointSchedule()
    f0, f1, f2 = (_Frame(_stamp_ms(j)) for j in range(3))
    s.offer(f0)
    s.offer(f2)
    assert s.release(0.050, 0.0, strict=True) == ([f0], 1)
    s.offer(f1)
    assert s.release(0.050, 0.02, strict=True) == ([f1], None)
    assert s.release(0.070, 0.02, strict=True) == ([f2], None) and s.lost == 0


def test_duplicates_and_ticks_before_the_stream_started_are_not_waited_for():
    s = SetpointSchedule()
    f5 = _Frame(_stamp_ms(5))
    assert s.offer(f5) and not s.offer(_Frame(_stamp_ms(5)))  # a keep-alive resend
    out, awaited = s.release(0.130, 0.0, strict=True)  # ticks 0-4 were never streamed
    assert out == [f5] and awaited is None and s.counters["before_stream"] == 5
    assert not s.offer(_Frame(_stamp_ms(5))) and s.counters["duplicates"] == 2
    # A frame of a wall-clock bridge (ms since its start, hours ahead) is refused, not waited for.
    assert not s.offer(_Frame(3_600_000)) and s.counters["refused"] == 1


def test_bad_lockstep_parameters_are_named():
    with pytest.raises(ParameterError, match="command_delay_s"):
        LockstepParams(command_delay_s=-0.01)
    with pytest.raises(ValueError, match="setpoint_time"):
        BridgeParams(setpoint_time="gps")


def test_stamp_mode_bridge_sends_every_command_with_its_stamp():
    wall = OffboardBridge(BridgeParams(), MOD)
    stamp = OffboardBridge(BridgeParams(setpoint_time="stamp"), MOD)
    for br in (wall, stamp):
        br.fc.connected = True
        br.fc.last_heartbeat_s = 0.0
    got = {"wall": [], "stamp": []}
    # Ten commands within 10 ms of wall time (a lockstep graph running faster than real time).
    for i in range(10):
        t = 1.0 + i * 0.001
        for name, br in (("wall", wall), ("stamp", stamp)):
            br.set_rates_thrust(t, [0.0, 0.0, 8.75], [0.0, 0.0, 0.1 * i], stamp_s=i * 0.02 + 0.029)
            got[name] += [m for m in br.tick(t) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert [m.time_boot_ms for m in got["stamp"]] == [i * 20 + 29 for i in range(10)]
    assert np.allclose([-m.body_yaw_rate for m in got["stamp"]], [0.1 * i for i in range(10)])  # FRD
    assert len(got["wall"]) < 3  # on wall time the stream is rate-limited to 100 Hz


def test_a_stream_that_starts_late_is_waited_for_from_then_on():
    """A graph behind the vehicle's clock (loaded machine, before arming): its first frames are late;
    from then on the FC waits for each tick instead of letting every later frame arrive late too."""
    s = SetpointSchedule(LockstepParams(command_delay_s=0.029))
    out, awaited = s.release(0.2, 0.0, strict=True)  # ticks 0..8 due, nothing streamed yet: not waited for
    assert out == [] and awaited is None and s.counters["before_stream"] == 9
    assert not s.offer(_Frame(_stamp_ms(3)))  # tick 3's frame, 6 ticks late
    assert s.counters["late"] == 1
    out, awaited = s.release(0.22, 0.1, strict=True)  # tick 9 is due: now awaited
    assert out == [] and awaited == 9
    f9 = _Frame(_stamp_ms(9))
    assert s.offer(f9)
    out, awaited = s.release(0.22, 0.15, strict=True)
    assert out == [f9] and awaited is None and s.lost == 0
