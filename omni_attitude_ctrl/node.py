"""The attitude_controller node: eq. 61-67 at 50 Hz.

A thin wrapper of :class:`omni_attitude_ctrl.attitude.AttitudeController`: ``state/odometry`` +
``reference/setpoint`` -> ``cmd/angular_velocity`` (body frame, rad/s), stamped with the
odometry stamp it answers (omni_ros.offboard_node explains the timing).  With
``law: geometric`` (seed 003) the attitude is controlled on board by the rate loop's moment law,
and this node forwards the reference body rate, as the ROS-free runner does.

Parameters: the AttitudeGains fields (``tau_att_s`` ...), unprefixed, applied at once.
"""

from __future__ import annotations

import numpy as np

from omni_attitude_ctrl.attitude import AttitudeController, AttitudeGains
from omni_ros.node_main import run_node
from omni_ros.offboard_node import OffboardCommandNode
from omni_model.state import Reference, RigidBodyState

LAWS = ("cascaded", "geometric")


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    return [("", AttitudeGains)], ["law", "time_mode"]


class AttitudeControllerNode(OffboardCommandNode):
    output_topic = "cmd/angular_velocity"

    def __init__(self) -> None:
        super().__init__("attitude_controller")
        self.law = self.parameters.declare_choice("law", "cascaded", LAWS,
                                                  "cascaded: eq. 65; geometric: forward the reference rate",
                                                  read_only=True)
        gains = self.parameters.declare("gains", AttitudeGains, on_change=self._on_gains)
        self.parameters.check_unknown_overrides()
        self.controller = AttitudeController(gains)
        self.get_logger().info(f"attitude controller up: law {self.law}, {self.time_mode}")

    def _on_gains(self, gains: AttitudeGains) -> None:
        self.controller.set_gains(gains)

    def compute(self, state: RigidBodyState, ref: Reference, dt: float) -> np.ndarray:
        if self.law == "geometric":
            return np.asarray(ref.angular_velocity_rad_s, dtype=float).copy()
        return self.controller.update(state.quaternion, ref, dt)


def main(args: list[str] | None = None) -> int:
    return run_node(AttitudeControllerNode, "attitude_controller", args)


if __name__ == "__main__":
    raise SystemExit(main())
