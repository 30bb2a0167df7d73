"""Graph test: a rotor fault injected into the running plant through its faults parameter and its service
``inject_fault`` (what omni fault calls).

Hover in lockstep; at 0.5 s the plant is told that rotor 3 stops at 1.0 s, and a malformed spec is refused
with its reason, by the parameter and by the service (which also refuses a rotor the vehicle lacks).  rotor/state shows the stop as ESC telemetry would; with fault.enabled the rate loop
names the rotor on rate_loop/status (its fault fields, and the reason) and on /diagnostics, and holds hover; the
recorded flight's report shows the fault, its detection and the reallocation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_ros import convert
from omni_bringup.cmd_fly import fly
from omni_model import load_vehicle, params_file

pytestmark = pytest.mark.graph

HOVER_S = 1.6
INJECT_AT_S = 0.5
FAULT_AT_S = 1.0
W_LIM = load_vehicle(params_file("vehicle.yaml")).motor.min_closed_loop_speed_rad_s


def test_a_stop_injected_at_runtime_shows_on_rotor_state_and_a_bad_spec_is_refused():
    answers = {}

    def inject(client):
        answers["bad"] = client.set("plant", "faults", "rotor:3:explode@1")
        answers["no_rotor"] = _inject(client, "rotor:9:stop@1")
        answers["good"] = client.set("plant", "faults", f"rotor:3:stop@{FAULT_AT_S:g}")
        answers["after"] = client.get("plant", ["faults"])["faults"]

    s = fly("hover", duration_s=HOVER_S, keep=("rotor/state",), timeout_s=150, actions=[(INJECT_AT_S, inject)])
    ok, reason = answers["bad"]
    assert not ok and "explode" in reason, reason
    assert answers["good"] == (True, ""), answers
    no_rotor = answers["no_rotor"]
    assert not no_rotor.accepted and "rotor = 9; allowed range [1, 8]" in no_rotor.message, no_rotor
    assert no_rotor.faults == ""           # nothing was added
    assert answers["after"] == f"rotor:3:stop@{FAULT_AT_S:g}"
    speeds = {convert.time_ns(m.header.stamp) * 1e-9: np.array(m.speed_rad_s) for m in s["_messages"]["rotor/state"]}
    before = [w for t, w in speeds.items() if t < FAULT_AT_S]
    late = [w for t, w in speeds.items() if t > FAULT_AT_S + 0.4]
    assert before and late
    assert min(abs(w[2]) for w in before) > W_LIM        # spinning before the fault
    assert max(abs(w[2]) for w in late) < W_LIM          # spun down below the back-EMF limit after it


def _inject(client, spec: str):
    from omni_msgs.srv import InjectFault

    from omni_ros import topics

    return client.call("plant", topics.INJECT_FAULT_SERVICE, InjectFault, InjectFault.Request(spec=spec))


def test_the_rate_loop_detects_an_injected_stop_names_the_rotor_and_holds_hover(tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus

    from diagnostics_reader import DiagnosticsReader, level_of
    from omni_bringup.graph import free_domain_id

    answers = {}
    domain = free_domain_id()
    diagnostics = DiagnosticsReader(domain)

    def inject(client):   # through the plant's service, as omni fault does
        answers["good"] = _inject(client, f"rotor:3:stop@{FAULT_AT_S:g}")

    bag_dir = tmp_path / "bag"
    try:
        s = fly("hover", duration_s=HOVER_S + 0.4, keep=("rate_loop/status", "sim/ground_truth", "reference/setpoint"),
                timeout_s=150,
                overrides={"rate_loop": {"fault.enabled": True}}, actions=[(INJECT_AT_S, inject)],
                record_dir=str(bag_dir), domain_id=domain)
    finally:
        diagnostics.close()
    assert s["node_exits"] is None, s["node_exits"]
    good = answers["good"]
    assert good.accepted and good.faults == f"rotor:3:stop@{FAULT_AT_S:g}", good
    named = [(convert.time_ns(m.header.stamp) * 1e-9, m.reason) for m in s["_messages"]["rate_loop/status"]
             if m.reason.startswith("rotor fault: rotor 3 ")]
    assert named, "rate_loop/status never named rotor 3"
    first_s = min(t for t, _ in named)
    print(f"named at {first_s:.3f} s ({first_s - FAULT_AT_S:.3f} s after the stop); max position error "
          f"{s['max_position_error_m'] * 1e3:.1f} mm")
    # detection takes tens of ms, and the rate loop publishes the status on the detection tick
    assert FAULT_AT_S < first_s <= FAULT_AT_S + 0.05 + 1e-9, named[:3]
    assert not any(m.safe_hold for m in s["_messages"]["rate_loop/status"])
    # The status's own fault fields, from the first status that names it on.
    fields = {(m.fault_rotor, m.fault_kind, m.fault_source, round(m.fault_detected_s, 6))
              for m in s["_messages"]["rate_loop/status"] if m.fault_rotor}
    assert len(fields) == 1, fields
    ((rotor, kind, source, detected_s),) = fields
    assert (rotor, kind, source) == (3, "stop", "esc") and FAULT_AT_S < detected_s <= first_s
    assert all(m.fault_rotor == 0 for m in s["_messages"]["rate_loop/status"]
               if convert.time_ns(m.header.stamp) * 1e-9 < FAULT_AT_S)
    # /diagnostics: the rate loop's "rotor faults" status, OK before (at 1 Hz), ERROR naming rotor 3 at once.
    faults = [st for st in diagnostics.statuses if st.name.endswith("rate_loop: rotor faults")]
    ok, error = (level_of(DiagnosticStatus(level=level)) for level in (DiagnosticStatus.OK, DiagnosticStatus.ERROR))
    levels = [level_of(st) for st in faults]
    assert error in levels and set(levels[:levels.index(error)]) <= {ok}, levels
    errors = [st for st in faults if level_of(st) == error]
    assert errors and errors[-1].message.startswith("rotor fault: rotor 3 stop (esc)"), [st.message for st in faults]
    assert {kv.key: kv.value for kv in errors[-1].values}["rotor"] == "3"
    assert s["max_position_error_m"] < 0.1, s["max_position_error_m"]

    # The recorded flight's report: the fault, its detection and the reallocation, from the bag alone.
    from omni_bringup import report

    fault = report.report(str(bag_dir), str(tmp_path / "report.png"))["fault"]
    print("report:", {k: v for k, v in fault.items() if k != "reason"})
    assert (fault["rotor"], fault["kind"], fault["source"]) == (3, "stop", "esc")
    assert FAULT_AT_S < fault["detected_s"] <= first_s          # the status reports what was detected before
    assert fault["detected_s"] <= fault["dropped_from_s"] <= fault["detected_s"] + 0.01   # reallocated at once
    assert fault["speed_before_rad_s"] > W_LIM > fault["speed_after_rad_s"]                # ESC telemetry
    assert fault["rmse_position_after_m"] < 0.06   # 41 mm: hover on seven rotors (max error 67.5 mm)
    assert (tmp_path / "report.png").stat().st_size > 10_000

    # The offboard side turns to the fault attitude: the trajectory node's setpoints follow the scenario until
    # the first stamp lookahead_s + two periods after the detection, then omni_model.fault_attitude's turn
    # engaged there -- the reference omni sim flies -- to the sample.
    from omni_model.fault_attitude import FaultAttitudeReference
    from omni_position_ctrl.trajectory import make_scenario
    from omni_ros import topics

    period = topics.OFFBOARD_PERIOD_S
    turn_s = math.ceil(round((detected_s + 0.1 + 2 * period) / period, 9)) * period   # lookahead_s 0.1 (default)
    scenario = make_scenario("hover")
    expected = FaultAttitudeReference(scenario, load_vehicle(params_file("vehicle.yaml")))
    expected.engage(turn_s, 3)
    setpoints = {round(convert.time_ns(m.header.stamp) * 1e-9, 6): m for m in s["_messages"]["reference/setpoint"]}
    after = [t for t in setpoints if t >= turn_s - 1e-9]
    assert after and max(after) > turn_s + 0.5, sorted(setpoints)[-3:]
    for t, m in setpoints.items():
        ref = (scenario if t < turn_s - 1e-9 else expected).sample(t)
        o = m.orientation
        assert np.allclose([o.w, o.x, o.y, o.z], ref.quaternion, atol=1e-9), (t, o, ref.quaternion)
        w = m.angular_velocity
        assert np.allclose([w.x, w.y, w.z], ref.angular_velocity_rad_s, atol=1e-9), (t, w)
    # omni fly's summary names the fault and the turn, and measures the attitude against the turned reference.
    assert (s["fault"]["rotor"], s["fault"]["detected_s"]) == (3, detected_s)
    assert s["fault"]["turn_s"] == pytest.approx(turn_s, abs=1e-9)
    assert s["fault"]["rmse_position_after_m"] < 0.06
    assert s["max_attitude_error_rad"] < 0.3, s["max_attitude_error_rad"]
    turned = setpoints[max(after)].orientation
    assert abs(turned.w) < 1.0 - 1e-4, turned    # the turn has begun by the end of the flight

    # ... and it is a function of the recording: the trajectory re-run on the bag turns at the same stamp.
    from omni_bringup.cmd_replay import rerun_node

    rerun = rerun_node(bag_dir, "trajectory", None, None, [])
    assert rerun["identical"], rerun["outputs"]


def test_the_trajectory_node_refuses_a_status_that_cannot_be_the_rate_loops_and_keeps_its_attitude():
    """A rotor the vehicle lacks, or a detection later than the status or not finite, turns nothing; the
    rate loop's own report then fixes the turn's stamp (omni_model.fault_attitude.fault_turn_index)."""
    import rclpy

    from omni_msgs.msg import RateLoopStatus

    from omni_bringup.graph import free_domain_id
    from omni_position_ctrl.trajectory_node import TrajectoryNode

    rclpy.init(args=["test", "--ros-args", "-p", "use_sim_time:=false", "-p", "time_mode:=realtime"],
               domain_id=free_domain_id())
    node = TrajectoryNode()
    try:
        def status(rotor: int, detected_s: float, stamp_s: float) -> RateLoopStatus:
            msg = RateLoopStatus(fault_rotor=rotor, fault_kind="stop", fault_source="esc", fault_detected_s=detected_s)
            msg.header.stamp = convert.to_time(int(round(stamp_s * 1e9)), is_ns=True)
            return msg

        node._next_index = 0   # nothing published yet: the turn is never late here
        for bad in (status(9, 1.0, 1.0), status(3, float("nan"), 1.0), status(3, 2.0, 1.0), status(3, -1.0, 1.0)):
            node._on_status(bad)
            assert node._fault_rotor == 0 and node._fault_engage_index is None, bad
        node._on_status(status(3, 1.018, 1.018))
        assert (node._fault_rotor, node._fault_engage_index) == (3, 58)   # 1.16 s
        node._on_status(status(5, 1.5, 1.5))                              # the first report holds
        assert (node._fault_rotor, node._fault_engage_index) == (3, 58)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
