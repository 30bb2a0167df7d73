"""The vehicle's 1 kHz motor speed controller (seed 000 §V-F, eq. 80-83).

The flight computer measures each motor's speed with the tachometer and sets
the ESC's PWM duty cycle, i.e. the motor voltage.  With the identified motor
model (eq. 47 with eq. 48)

    dW/dt = G (u - u_bar(|W|)),   G = k_e / (J_rot R)  (Table III: 992.6 (rad/s^2)/V),

the feedback-linearising voltage command eq. 81

    u_cmd = (1/G) (k_p e + k_i int e dt) + u_bar(|W|),   e = W_cmd - W,

makes the speed follow eq. 80 (first order with tau_mot) up to the integral's
slow zero, with the PI gains eq. 82-83.  The command is saturated to the
voltage the ESC can apply, [0, battery voltage]: the ESC reverses by
commutation order, never by a negative voltage (§IV-B).  The integral is
frozen while the voltage is saturated in the direction of the error
(conditional integration) so it does not wind up.

All speeds here are magnitudes in the motor's current commutation direction;
the plant (``omni_sim.plant``) handles the sign and the reversal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from omni_model.params import ParameterError, spec, validate
from omni_model.vehicle import MotorParams


@dataclass(frozen=True)
class MotorControlGains:
    """Motor control time constants (Table IV)."""

    tau_mot_s: float = spec("motor speed control time constant tau_mot (eq. 80)", "s", 0.0, 10.0,
                            exclusive_minimum=True, default=0.032)
    tau_mot_int_s: float = spec("motor speed control integral time constant tau_mot,int (eq. 82-83)", "s",
                                0.0, 100.0, exclusive_minimum=True, default=0.199)

    def __post_init__(self) -> None:
        validate(self, "motor_control.")
        if self.tau_mot_int_s <= self.tau_mot_s:
            raise ParameterError(
                f"motor_control.tau_mot_int_s = {self.tau_mot_int_s} must exceed motor_control.tau_mot_s = "
                f"{self.tau_mot_s} (eq. 82-83 need tau_mot,int > tau_mot for positive gains)"
            )

    @property
    def k_p(self) -> float:
        """Eq. 82: k_mot,p = tau_int / (tau (tau_int - tau)), 1/s."""
        return self.tau_mot_int_s / (self.tau_mot_s * (self.tau_mot_int_s - self.tau_mot_s))

    @property
    def k_i(self) -> float:
        """Eq. 83: k_mot,i = 1 / (tau (tau_int - tau)), 1/s^2."""
        return 1.0 / (self.tau_mot_s * (self.tau_mot_int_s - self.tau_mot_s))


class MotorController:
    """Eq. 81 for all motors: speed commands and measurements in, saturated voltages out.

    Stateless: the integrals are passed in and returned, so the plant stays a
    pure function of its state.
    """

    def __init__(self, motor: MotorParams, gains: MotorControlGains | None = None) -> None:
        self.motor = motor
        self.gains = gains if gains is not None else MotorControlGains()
        self._inv_gain = 1.0 / motor.voltage_gain
        self._kp = self.gains.k_p
        self._ki = self.gains.k_i
        self._u_max = motor.battery_voltage_V
        self._cu = (motor.cu2, motor.cu1, motor.cu0)

    @property
    def inverse_gain(self) -> float:
        """R J_rot / k_e of eq. 81, V per (rad/s^2)."""
        return self._inv_gain

    @property
    def max_voltage_V(self) -> float:
        """Upper voltage limit (battery)."""
        return self._u_max

    def steady_state_voltage(self, speed_rad_s: float) -> float:
        """Eq. 49 on a float: u_bar(|W|) in V."""
        w = abs(speed_rad_s)
        cu2, cu1, cu0 = self._cu
        return (cu2 * w + cu1) * w + cu0

    def voltage(self, speed_cmd_rad_s: float, speed_rad_s: float, integral_rad: float,
                dt: float) -> tuple[float, float, bool]:
        """One controller tick for one motor (eq. 81).

        ``speed_cmd_rad_s`` and ``speed_rad_s`` are magnitudes in the current
        commutation direction; ``integral_rad`` is int e dt.  Returns (voltage V
        within [0, battery], new integral, saturated).
        """
        if not dt > 0.0:
            raise ValueError(f"dt = {dt!r} s; allowed range (0, inf) s")
        error = speed_cmd_rad_s - speed_rad_s
        cu2, cu1, cu0 = self._cu
        w = abs(speed_rad_s)
        feed_forward = (cu2 * w + cu1) * w + cu0
        integral_new = integral_rad + error * dt
        u = self._inv_gain * (self._kp * error + self._ki * integral_new) + feed_forward
        if u > self._u_max:
            if error > 0.0:
                integral_new = integral_rad  # conditional integration: no wind-up against the battery limit
            return self._u_max, integral_new, True
        if u < 0.0:
            if error < 0.0:
                integral_new = integral_rad
            return 0.0, integral_new, True
        return u, integral_new, False

    def voltages(self, speed_cmd_rad_s: Sequence[float], speed_rad_s: Sequence[float],
                 integral_rad: Sequence[float], dt: float) -> tuple[list[float], list[float], list[bool]]:
        """:meth:`voltage` for every motor (lists in, lists out)."""
        out_u: list[float] = []
        out_i: list[float] = []
        out_s: list[bool] = []
        for cmd, speed, integral in zip(speed_cmd_rad_s, speed_rad_s, integral_rad):
            u, i, s = self.voltage(cmd, speed, integral, dt)
            out_u.append(u)
            out_i.append(i)
            out_s.append(s)
        return out_u, out_i, out_s
