"""Hostile inputs against the live graph: an rclpy publisher in this process injects them mid-flight.

Every case is one measured on main before the input hygiene (omni_model.input_guard):

* lockstep hover: 25 extra ``cmd/thrust`` (paired by count: RMSE 8.98 m), a mocap position of 1e30
  (15.3 m error), future-stamped ``mocap/pose`` ("mocap stale" for >= 12 s), future-stamped
  ``reference/setpoint`` (RMSE 1.57 m), odometry at 1e30 (9.75 m), wrong frame ids, a ``/clock``
  with seconds beyond int32 (five nodes died) and one going backwards.  Now: no node exits, the
  hover error stays at its millimetres and the rate loop reports the dropped commands.
* realtime hover: SIGSTOP of position_controller, then of attitude_controller, for 2 s each (no
  safe hold, each cmd/angular_velocity re-applied the last thrust): now safe hold within
  command_delay_s + command_timeout_s + one offboard period, the reason naming the silent input;
  and a future-stamped ``imu`` (the loop published nothing for >= 4.5 s) costs no gap.

The plant pauses while an action runs (omni_bringup.cmd_fly), so each injection lands at a known
simulated time.  The machine is shared: each flight is a few simulated seconds.
"""

from __future__ import annotations

import os
import re
import signal
import time

import numpy as np
import pytest

from omni_ros import convert, topics
from omni_bringup.cmd_fly import fly

pytestmark = pytest.mark.graph

HOVER_HEIGHT_CHECK_S = 0.3  # the ground truth's first samples are skipped by the flight metrics anyway


class Injector:
    """A node of this process that publishes hostile messages into the graph's domain."""

    def __init__(self, domain: int, namespace: str, lockstep: bool, clock_topic: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("hostile_injector", namespace=namespace, context=self.context)
        self.lockstep = lockstep
        self.clock_topic = clock_topic
        self._pubs: dict[str, object] = {}

    def publisher(self, name: str):
        """The publisher of ``name`` (made once; made early, it is matched before it is needed)."""
        pub = self._pubs.get(name)
        if pub is None:
            pub = self.node.create_publisher(topics.msg_class(topics.topic(name).msg_type),
                                             self.clock_topic if name == "/clock" else name,
                                             topics.qos(name, self.lockstep))
            self._pubs[name] = pub
        return pub

    def publish(self, name: str, messages: list, subscribers: int = 1, timeout_s: float = 20.0) -> None:
        pub = self.publisher(name)
        deadline = time.monotonic() + timeout_s
        while pub.get_subscription_count() < subscribers:
            assert time.monotonic() < deadline, f"no subscriber of {name} matched the injector"
            time.sleep(0.05)
        for m in messages:
            pub.publish(m)
        if self.lockstep:
            from rclpy.duration import Duration

            pub.wait_for_all_acked(Duration(seconds=5.0))

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def graph_handle(monkeypatch):
    """The Graph that fly() builds (its processes, for the signals)."""
    import omni_bringup.graph as graph_module

    captured = {}

    class CapturingGraph(graph_module.Graph):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            captured["graph"] = self

    monkeypatch.setattr(graph_module, "Graph", CapturingGraph)
    return captured


def _vec_msgs(stamps_s, value):
    return [convert.vector3_msg(t, value) for t in stamps_s]


def _hostile_lockstep_actions(injector_box, domain, namespace, clock_topic):
    """(sim time, action) pairs of the lockstep flight; each injection stamped relative to its time."""
    def injector():
        if "i" not in injector_box:
            injector_box["i"] = Injector(domain, namespace, True, clock_topic)
        return injector_box["i"]

    def extra_thrusts(t):
        # 25 extra cmd/thrust between the real ones, asking for a climb at 30 N (hover is ~8.8 N).
        injector().publish("cmd/thrust", _vec_msgs([t + 0.0005 * k + 0.0001 for k in range(25)], [0.0, 0.0, 30.0]),
                           subscribers=2)

    def mocap_far_away(t):
        injector().publish("mocap/pose", [convert.pose_msg(t + 0.001, [1e30, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])])

    def mocap_future(t):
        injector().publish("mocap/pose", [convert.pose_msg(t + 1000.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),
                                          convert.pose_msg(t + 0.2, [0.3, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),
                                          convert.pose_msg(t + 0.0301, [0.3, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])])

    def reference_future(t):
        from omni_model.state import Reference

        ref = Reference(t, np.array([5.0, 0.0, 3.0]), np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                        np.zeros(3), np.zeros(3))
        injector().publish("reference/setpoint", [convert.full_state_msg(ref, t + 1000.0),
                                                  convert.full_state_msg(ref, t + 0.5)], subscribers=2)

    def odometry_far_away(t):
        from omni_model.state import RigidBodyState

        far = RigidBodyState(np.array([1e30, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
        injector().publish("state/odometry", [convert.odometry_msg(t + 0.0411, far)], subscribers=2)

    def wrong_frame(t):
        m = convert.pose_msg(t + 0.001, [0.5, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], frame="map")
        injector().publish("mocap/pose", [m])

    def bad_clock(t):
        from rosgraph_msgs.msg import Clock
        from builtin_interfaces.msg import Time

        overflow = Clock(clock=Time(sec=-(2**31), nanosec=0))   # seconds beyond int32, wrapped
        backwards = Clock(clock=Time(sec=0, nanosec=1_000_000))
        # One at a time: rclpy's /clock reader keeps one message (best effort, depth 1).
        injector().publish("/clock", [overflow], subscribers=6)
        time.sleep(0.5)
        injector().publish("/clock", [backwards], subscribers=6)

    return [(0.6, lambda c: extra_thrusts(0.6)), (0.8, lambda c: mocap_far_away(0.8)),
            (1.0, lambda c: mocap_future(1.0)), (1.2, lambda c: reference_future(1.2)),
            (1.4, lambda c: odometry_far_away(1.4)), (1.6, lambda c: wrong_frame(1.6)),
            (1.8, lambda c: bad_clock(1.8))]


def test_lockstep_hover_survives_hostile_messages_and_reports_them(graph_handle):
    from omni_bringup.graph import free_domain_id

    domain = free_domain_id()
    box: dict = {}
    try:
        s = fly("hover", duration_s=2.4, timeout_s=300, domain_id=domain,
                actions=_hostile_lockstep_actions(box, domain, topics.DEFAULT_NAMESPACE, "/clock"))
    finally:
        if "i" in box:
            box["i"].close()
    assert s["node_exits"] is None, s["node_exits"]
    # The hover test's bound (test_graph): millimetres, as if nothing had been injected.
    assert s["max_position_error_m"] < 0.01, (s["max_position_error_m"], s["rate_loop"])
    # The 25 extra thrusts are dropped as unpaired and counted where `omni fly` reads them.
    assert s["rate_loop"]["rejected_inputs"] >= 25, s["rate_loop"]
    assert not s["rate_loop"]["safe_hold"], s["rate_loop"]


def _hold_transitions(status_msgs):
    """(stamp s, safe_hold, reason) at each change of safe_hold or of its reason in rate_loop/status."""
    out, last = [], (False, "")
    for m in status_msgs:
        # The reason without its figures (ages change in every message).
        state = (bool(m.safe_hold), re.sub(r" \(.*?\)", "", m.reason) if m.safe_hold else "")
        if state != last:
            last = state
            out.append((convert.time_s(m.header.stamp), state[0], state[1]))
    return out


def test_realtime_safe_hold_after_sigstop_of_either_controller_names_the_silent_input(graph_handle):
    from omni_bringup.graph import free_domain_id

    domain = free_domain_id()
    box: dict = {}
    # The attitude controller first: while cmd/thrust is stale the hold commands zero body rate, and
    # over 2 s without attitude control the vehicle drifts far (the position controller's stop last).
    stop_rate_s, stop_thrust_s, pause_s = 1.0, 4.0, 2.0
    future_imu_s = 3.4

    def signal_node(name, sig):
        def act(client):
            os.kill(graph_handle["graph"].processes[name].process.pid, sig)
        return act

    def future_imu(client):
        box["i"].publish("imu", [convert.imu_msg(future_imu_s + 1000.0, [0.0, 0.0, 0.0]),
                                 convert.imu_msg(future_imu_s + 0.2, [0.0, 0.0, 0.0]),
                                 convert.imu_msg(future_imu_s + 0.01, [0.0, 0.0, 0.0])])

    actions = [(stop_rate_s, signal_node("attitude_controller", signal.SIGSTOP)),
               (stop_rate_s + pause_s, signal_node("attitude_controller", signal.SIGCONT)),
               (future_imu_s, future_imu),
               (stop_thrust_s, signal_node("position_controller", signal.SIGSTOP)),
               (stop_thrust_s + pause_s, signal_node("position_controller", signal.SIGCONT))]
    # Made before the flight: built during the action (the plant paused), a context, a node and the
    # publisher's matching took 0.3 s on a loaded machine.
    box["i"] = Injector(domain, topics.DEFAULT_NAMESPACE, False, "/clock")
    box["i"].publisher("imu")
    try:
        # The per-input watchdogs under test, apart from the deadline monitor's own hold: with it, a
        # loop already DEGRADED (its rate below 0.8 x 500 Hz, seen at the start of this flight) would
        # hold before the stops and no input's hold would start in their windows.
        s = fly("hover", duration_s=8.0, timeout_s=400, domain_id=domain, time_mode="realtime", actions=actions,
                keep=("sim/ground_truth", "rate_loop/status", "rotor/command"),
                watch=("rate_loop/status", "rotor/command"),
                overrides={"rate_loop": {"deadline.safe_hold_when_degraded": False}})
    finally:
        if "i" in box:
            box["i"].close()
    assert s["node_exits"] is None, s["node_exits"]
    timeout_s, delay_s, period_s = 0.25, 0.039, topics.OFFBOARD_PERIOD_S
    changes = _hold_transitions(s["_messages"]["rate_loop/status"])
    print("rate_loop/status safe-hold changes:", *(f"{t:.3f} {'on' if on else 'off'} {r}" for t, on, r in changes),
          sep="\n  ")
    holds = [(t, reason) for t, on, reason in changes if on]
    latencies = {}
    assert len(holds) >= 2, changes
    for stop_s, silent in ((stop_rate_s, "cmd/angular_velocity"), (stop_thrust_s, "cmd/thrust")):
        # (While an action runs the plant is paused: the status says imu and rotor/state are stale then.)
        held = [(t, r) for t, r in holds if stop_s <= t < stop_s + pause_s and r.startswith(silent)]
        assert held, (silent, changes)
        t_hold, reason = held[0]
        latency = t_hold - stop_s
        # The last command was sent at the latest at the stop and acts command_delay_s after it was sent; the
        # hold comes command_timeout_s after that, at the next tick (earlier when the controller was lagging
        # behind the states before it was stopped, as on a loaded machine).
        assert 0.0 < latency <= delay_s + timeout_s + period_s, (silent, latency, changes)
        latencies[silent] = latency
        if silent == "cmd/angular_velocity":
            # Left once the controller is back (it first answers its backlog of states, whose commands are
            # now too old and dropped: up to 0.6 s seen on a loaded machine).  Not asserted after the
            # position controller's stop: 2 s of hold at zero body rate leave the vehicle far off, falling.
            assert any(not on and stop_s + pause_s <= t < stop_s + pause_s + 1.5 for t, on, _ in changes), changes
    # The future-stamped imu did not stop the loop (on main: nothing for >= 4.5 s).  The monitor reads
    # rotor/command best effort, and on a loaded machine it misses samples (gaps of 75 ms seen at load 20
    # away from any injection): the bound is command_timeout_s, a gap that would matter to the vehicle.
    stamps = np.array(sorted(convert.time_ns(m.header.stamp) for m in s["_messages"]["rotor/command"])) * 1e-9
    window = stamps[(stamps > future_imu_s - 0.1) & (stamps < future_imu_s + 0.5)]
    assert window.size > 1 and np.max(np.diff(window)) < timeout_s, window
    assert not np.any(stamps > future_imu_s + 100.0)
    print(f"safe hold latency after SIGSTOP (s): {latencies}")
