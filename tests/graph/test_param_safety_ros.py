"""The parameter callback (omni_ros.ros_params) never raises: every failure is a refusal with its reason.

In-process rclpy nodes: a bare node with the cores' dataclasses declared through NodeParameters (the
machinery every node uses), and the real rate_loop node for the allocator.* retune.
"""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from omni_model.geometric_law import GeometricGains, check_gain_conditions  # noqa: E402
from omni_attitude_ctrl.attitude import AttitudeGains  # noqa: E402
from omni_bringup.graph import free_domain_id  # noqa: E402
from omni_ros.ros_params import NodeParameters  # noqa: E402
from omni_model import load_vehicle, params_file  # noqa: E402
from omni_mocap_bridge.observer import ObserverParams  # noqa: E402
from omni_sim.plant import PlantParams  # noqa: E402

TABLE_IV_TAU_ATT_I_S = 1.5
TABLE_IV_TAU_MOT_S = 0.032
DRAG_MARGIN_N = 0.15


@pytest.fixture
def bare_node():
    made = []

    def make(name: str):
        context = Context()
        rclpy.init(args=["test"], context=context, domain_id=free_domain_id())
        node = Node(name, context=context)
        made.append((node, context))
        return node

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _set(node, name, value):
    return node.set_parameters([Parameter(name, value=value)])[0]


@pytest.mark.parametrize("value", [5e-324, 1e-6, 0.0, -1.0, math.nan, math.inf])
def test_attitude_tau_att_i_that_crashed_or_destabilised_is_refused_and_the_old_value_kept(bare_node, value):
    node = bare_node("attitude_controller")
    params = NodeParameters(node)
    applied = []
    params.declare("gains", AttitudeGains, on_change=applied.append)
    result = _set(node, "tau_att_i_s", value)
    assert not result.successful and "tau_att_i_s" in result.reason
    assert node.get_parameter("tau_att_i_s").value == TABLE_IV_TAU_ATT_I_S
    assert params.value("gains").tau_att_i_s == TABLE_IV_TAU_ATT_I_S and not applied


def test_a_change_that_breaks_the_cascades_time_scale_separation_is_refused(bare_node):
    node = bare_node("attitude_controller")
    params = NodeParameters(node)
    params.declare("gains", AttitudeGains)
    result = _set(node, "tau_att_i_s", 0.1)      # in range alone; k_att,p = 25.1 /s > 1/tau_omega = 22.7 /s
    assert not result.successful and "k_att,p" in result.reason and "1/tau_omega" in result.reason
    assert params.value("gains").tau_att_i_s == TABLE_IV_TAU_ATT_I_S
    assert _set(node, "tau_att_i_s", 0.2).successful      # 15.1 /s: accepted


@pytest.mark.parametrize("name, value", [("plant.tau_mot_s", 5e-324), ("plant.integration_step_s", 5e-324),
                                         ("plant.tau_mot_int_s", 0.04)])
def test_plant_values_that_killed_the_plant_are_refused(bare_node, name, value):
    node = bare_node("plant")
    params = NodeParameters(node)
    params.declare("plant", PlantParams, "plant.")
    result = _set(node, name, value)
    assert not result.successful and name.split(".")[1] in result.reason
    assert params.value("plant").tau_mot_s == TABLE_IV_TAU_MOT_S


def test_observer_steps_that_would_hang_the_prediction_are_refused(bare_node):
    node = bare_node("mocap_bridge")
    params = NodeParameters(node)
    params.declare("observer", ObserverParams, "observer.")
    result = _set(node, "observer.propagation_step_s", 5e-324)
    assert not result.successful and "propagation_step_s" in result.reason


def test_any_exception_while_applying_is_a_refusal_and_undoes_the_other_groups(bare_node):
    node = bare_node("attitude_controller")
    params = NodeParameters(node)
    good = []
    params.declare("first", AttitudeGains, on_change=good.append)

    def explode(value):
        raise ZeroDivisionError("float division by zero")

    params.declare("second", ObserverParams, "observer.", on_change=explode)
    results = node.set_parameters_atomically([Parameter("tau_att_s", value=0.5),
                                              Parameter("observer.stale_after_s", value=0.2)])
    assert not results.successful and "ZeroDivisionError" in results.reason and "keeping the old value" in results.reason
    # The first group was applied, then undone: its on_change saw the new value and then the old one.
    assert [g.tau_att_s for g in good] == [0.5, 0.39]
    assert params.value("first").tau_att_s == 0.39 and node.get_parameter("tau_att_s").value == 0.39
    assert params.value("second").stale_after_s == 0.1


def test_a_builder_that_raises_anything_is_a_refusal(bare_node):
    node = bare_node("attitude_controller")
    params = NodeParameters(node)

    def build(values):
        if values["tau_att_s"] > 1.0:
            raise OverflowError("math range error")
        return AttitudeGains(**values)

    params.declare("gains", AttitudeGains, build=build)
    result = _set(node, "tau_att_s", 2.0)
    assert not result.successful and "math range error" in result.reason
    assert params.value("gains").tau_att_s == 0.39


def test_seed_003_gain_conditions_are_kept_on_change(bare_node):
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))
    node = bare_node("position_controller")
    params = NodeParameters(node)
    params.declare("geometric", GeometricGains, "geometric.")
    params.add_check(("geometric",), lambda g: check_gain_conditions(g, lee.body.mass_kg, lee.inertia))
    result = _set(node, "geometric.k_omega", 0.28)              # eq. 21 needs k_omega > c2 + 1/4 = 0.3
    assert not result.successful and "eq. 21" in result.reason
    result = _set(node, "geometric.k_v", 0.3)                   # eq. 12 needs k_v > c1 + 1/4 = 0.35
    assert not result.successful and "eq. 12" in result.reason
    assert params.value("geometric") == GeometricGains()
    assert _set(node, "geometric.k_omega", 1.5).successful


def test_a_condition_broken_at_start_does_not_block_other_changes(bare_node):
    # Seed 003's default gains miss eq. 21 on the cube (lambda_min(J) = 0.0113 kg m^2): the node still starts
    # and still accepts changes that break nothing new.
    cube = load_vehicle(params_file("vehicle.yaml"))
    node = bare_node("position_controller")
    params = NodeParameters(node)
    params.declare("geometric", GeometricGains, "geometric.")
    params.add_check(("geometric",), lambda g: check_gain_conditions(g, cube.body.mass_kg, cube.inertia))
    assert _set(node, "geometric.k_p", 4.0).successful
    assert not _set(node, "geometric.k_v", 0.3).successful         # eq. 12 newly broken
    # A change that happens to meet eq. 21, and the way back to the start value (found by omni fuzz: the
    # shipped c2 could not be restored once a subnormal c2 had been accepted).
    assert _set(node, "geometric.c2", 5e-324).successful
    assert _set(node, "geometric.c2", 0.05).successful


@pytest.fixture
def rate_loop_node():
    context_args = ["test"]
    rclpy.init(args=context_args, domain_id=free_domain_id())
    from omni_allocator.node import RateLoopNode

    node = RateLoopNode()
    yield node
    node.close()
    node.destroy_node()
    rclpy.try_shutdown()


def test_rate_loop_allocator_retune_keeps_the_section_vii_rules(rate_loop_node):
    node = rate_loop_node
    allocator = node.onboard.allocator
    assert allocator.params.reversal_drag_margin_N == DRAG_MARGIN_N and allocator.params.no_reversal_against_held
    result = _set(node, "allocator.epsilon", 0.9)
    assert result.successful
    node._apply_pending()           # the next tick takes the change
    assert allocator.params.epsilon == 0.9
    assert allocator.params.reversal_drag_margin_N == DRAG_MARGIN_N and allocator.params.no_reversal_against_held
    # Turning a rule off goes through the loop's own parameter, and keeps epsilon.
    assert _set(node, "no_reversal_against_held", False).successful
    node._apply_pending()
    assert allocator.params.no_reversal_against_held is False and allocator.params.epsilon == 0.9


def test_rate_loop_refuses_tau_omega_shorter_than_five_periods(rate_loop_node):
    node = rate_loop_node
    # At 100 Hz five periods are 0.05 s, longer than the default tau_omega (0.044 s): refused, across groups.
    result = _set(node, "rate_hz", 100.0)
    assert not result.successful and "5 periods" in result.reason and "tau_omega_s" in result.reason
    assert node.get_parameter("rate_hz").value == 500.0
    assert _set(node, "tau_omega_s", 0.06).successful
    assert _set(node, "rate_hz", 100.0).successful
