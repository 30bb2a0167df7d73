"""The position_controller node: eq. 56-60 (or seed 003's force law eq. 8-9) at 50 Hz.

A thin wrapper of :class:`omni_position_ctrl.position.PositionController` (and
:class:`omni_position_ctrl.geometric.GeometricPositionController` for ``law: geometric``):
``state/odometry`` + ``reference/setpoint`` -> ``cmd/thrust`` (body frame, N), stamped with the
odometry stamp it answers (omni_ros.offboard_node explains the timing).

Parameters: the PositionGains fields (``tau_pos_s`` ...), unprefixed; ``geometric.*``; ``law``;
the vehicle (mass, gravity).  A gain change is applied at once: the controller recomputes
eq. 58-60 from the time constants (PositionController.set_gains).
"""

from __future__ import annotations

import numpy as np

from omni_model.geometric_law import GeometricGains, check_gain_conditions
from omni_ros.node_main import run_node
from omni_ros.offboard_node import OffboardCommandNode
from omni_model.state import Reference, RigidBodyState
from omni_position_ctrl.geometric import GeometricPositionController
from omni_position_ctrl.position import PositionController, PositionGains

LAWS = ("cascaded", "geometric")


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    return [("", PositionGains), ("geometric.", GeometricGains)], ["law", "time_mode"]


class PositionControllerNode(OffboardCommandNode):
    output_topic = "cmd/thrust"

    def __init__(self) -> None:
        super().__init__("position_controller")
        vehicle = self.parameters.declare_vehicle()
        self.law = self.parameters.declare_choice("law", "cascaded", LAWS,
                                                  "cascaded: eq. 57; geometric: seed 003 eq. 8-9", read_only=True)
        mass, g = vehicle.body.mass_kg, vehicle.body.gravity_m_s2
        gains = self.parameters.declare("gains", PositionGains, on_change=self._on_gains)
        geometric = self.parameters.declare("geometric", GeometricGains, "geometric.", on_change=self._on_geometric)
        # Seed 003 eq. 12 (and 21) with this vehicle: a change that breaks one is refused.
        self.parameters.add_check(("geometric",), lambda g: check_gain_conditions(
            g, vehicle.body.mass_kg, vehicle.inertia))
        self.parameters.check_unknown_overrides()
        if self.law == "cascaded":
            self.controller = PositionController(gains, mass, g)
        else:
            self.controller = GeometricPositionController(geometric, mass, g)
        self.get_logger().info(f"position controller up: law {self.law}, {self.time_mode}")

    def _on_gains(self, gains: PositionGains) -> None:
        if self.law == "cascaded":
            self.controller.set_gains(gains)

    def _on_geometric(self, gains: GeometricGains) -> None:
        if self.law == "geometric":
            self.controller.set_gains(gains)

    def compute(self, state: RigidBodyState, ref: Reference, dt: float) -> np.ndarray:
        return self.controller.update(state, ref, dt)

    def fallback(self) -> np.ndarray:
        last = getattr(self, "_last_good", None)
        if last is not None:
            return last.copy()
        return np.array([0.0, 0.0, self.controller.mass_kg * self.controller.gravity_m_s2])  # hover


def main(args: list[str] | None = None) -> int:
    return run_node(PositionControllerNode, "position_controller", args)


if __name__ == "__main__":
    raise SystemExit(main())
