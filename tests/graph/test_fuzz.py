"""`omni fuzz` in short: hostile parameters and inputs on a live lockstep graph, faults on a realtime one.

The full runs (`omni fuzz all --json`: every parameter of every node, every input phase, SIGSTOP and
SIGKILL of every node) take minutes; these check the fuzzer and the properties that must hold on
every sample: no node dies, no non-finite number reaches a rotor, no refused value is applied and no
invalid one is accepted, a stopped controller is reported, a killed node is named.
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy")

from omni_bringup import fuzz  # noqa: E402

COMMAND_TIMEOUT_S = 0.25     # rate_loop command_timeout_s (params/control.yaml)
COMMAND_DELAY_S = 0.039      # rate_loop command_delay_s (params/sim.yaml): a command acts 39 ms after it is sent
OFFBOARD_PERIOD_S = 0.02     # the 50 Hz offboard loop
# The fuzzer times the hold on the wall clock, from its SIGSTOP to reading the loop's "SAFE HOLD" line
# (the loop ticks every 2 ms; its line crosses a pipe and the graph's reader thread): a few ms either way,
# more on a loaded machine.
ONBOARD_TIME_VIEW_S = 0.05

# Input phases whose handling main already gets right (the values never reach a rotor), one per kind of
# input: a command, the gyro, a pose, the reference.
PHASES = (("cmd/thrust", "nan"), ("imu", "inf"), ("mocap/pose", "zero quaternion"),
          ("reference/setpoint", "wrong frame_id"))


# Values in range that crashed a node or flew a hover into 10.7 m of error (all must be refused now).
ISSUE_VALUES = (("attitude_controller", "tau_att_i_s", 5e-324), ("attitude_controller", "tau_att_i_s", 1e-6),
                ("attitude_controller", "tau_att_s", 1e-300), ("plant", "plant.tau_mot_s", 5e-324))


@pytest.fixture(scope="module")
def lockstep_report():
    return fuzz.run("params+inputs", short=True, only_phases=PHASES, pinned=ISSUE_VALUES)


def test_the_values_that_killed_nodes_are_refused_by_the_live_nodes(lockstep_report):
    r = lockstep_report
    assert [(c["node"], c["name"], c["value"]) for c in r.pinned_cases] == list(ISSUE_VALUES)
    for case in r.pinned_cases:
        assert not case["accepted"] and case["name"].split(".")[-1] in case["reason"], case
        assert case["value_after"] != case["value"]
    assert r.node_crashes == 0, r.crashes


def test_hostile_parameters_on_every_node_break_nothing(lockstep_report):
    r = lockstep_report
    assert r.parameter_updates == 120 + len(ISSUE_VALUES)
    assert set(r.parameter_nodes) == {"plant", "mocap_bridge", "trajectory", "position_controller",
                                      "attitude_controller", "rate_loop"}
    assert r.unanswered_parameter_calls == 0
    assert r.node_crashes == 0, r.crashes
    assert r.refused_values_applied == 0, r.refused_value_examples
    assert r.invalid_values_accepted == 0, r.invalid_accepted_examples
    # Valid values were applied (and put back) while it flew: the hover held.
    assert r.params_max_position_error_m < 0.1


def test_injected_inputs_never_reach_a_rotor(lockstep_report):
    r = lockstep_report
    assert r.input_phases == len(PHASES)
    assert {(p["topic"], p["variant"]) for p in r.phases} == set(PHASES)
    for phase in r.phases:
        assert "not_sent" not in phase and math.isfinite(phase["max_position_error_m"]), phase
    assert r.rotor_commands > 500                 # the monitor saw the loop fly
    assert r.nonfinite_rotor_commands == 0
    assert r.node_crashes == 0, r.crashes
    for phase in r.phases:
        assert isinstance(phase["rejected_inputs"], int) and "safe_hold" in phase   # reported per phase


def test_every_hostile_parameter_case_is_classified():
    # The cases for a bounded double: the non-finite ones must be refused, the range edges may be taken.
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor

    descriptor = ParameterDescriptor(type=fuzz.P_DOUBLE, floating_point_range=[
        FloatingPointRange(from_value=0.1, to_value=100.0, step=0.0)])
    cases = {c.label: c for c in fuzz.parameter_cases("tau_att_s", descriptor, 0.39)}
    for label in ("nan", "+inf", "-inf", "+subnormal", "-1e300", "just beyond min", "int64 max", "long string"):
        assert cases[label].must_refuse, label
    for label in ("range min 0.1", "range max 100", "valid (current)"):
        assert not cases[label].must_refuse, label
    assert len(fuzz.input_phase_names()) >= 50


def test_a_stopped_offboard_side_is_held_and_a_killed_node_named():
    # SIGSTOP of the mocap bridge: both controllers lose their state estimate and stop commanding.
    r = fuzz.run("faults", short=True, stop_nodes=("mocap_bridge",), kills=("trajectory",))
    assert r.node_crashes == 0, r.crashes
    assert r.nonfinite_rotor_commands == 0
    (latency,) = r.safe_hold_latency_s["mocap_bridge 0.5 s"]
    assert latency is not None, r.fault_phases
    # The last command before the stop acts COMMAND_DELAY_S after it was sent and goes stale COMMAND_TIMEOUT_S
    # later; it was sent at most one offboard period before the stop.
    hold = COMMAND_DELAY_S + COMMAND_TIMEOUT_S
    assert hold - OFFBOARD_PERIOD_S - ONBOARD_TIME_VIEW_S <= latency <= hold + OFFBOARD_PERIOD_S + ONBOARD_TIME_VIEW_S
    (kill,) = r.kills
    assert kill["node"] == "trajectory" and kill["supervisor_named_it"] and "trajectory" in kill["exit"]
    assert not kill.get("others_crashed")
