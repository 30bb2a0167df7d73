"""Onboard rotor-fault detection: ESC telemetry and the torque residual, in the 500 Hz rate loop.

Two independent detectors, each with a threshold and a time the threshold must be exceeded for:

* **ESC telemetry** (``rotor/state``): the motor loop eq. 80-83 makes a rotor's speed follow its command
  as a first-order lag of tau_mot (Table IV) after the motor delay (Fig. 10).  The detector runs that
  model on the commands it sent; a rotor whose measured speed leaves the model by more than
  ``speed_error_rad_s`` for ``speed_error_time_s`` has failed (``stop`` if it is losing speed against its
  command, ``stuck`` if it holds a speed it is not commanded); so has one whose speed deficit (model minus
  measured magnitude) summed above ``speed_deficit_drift_rad_s`` (a CUSUM) reaches
  ``speed_deficit_evidence_rad``: a rotor stopped at the band edge loses speed too slowly for the first
  rule within 50 ms (at 178 rad/s it is 80 rad/s off its model after 70 ms; the sum names it in 46 ms).
  A commanded reversal is judged by time
  instead: the measured direction must follow within ``reversal_timeout_s`` (braking plus the open-loop
  band, §III-B), else ``no-reverse``.
* **Torque residual** (gyro only): the torque the body's angular acceleration implies, eq. 54 solved for
  t, ``J w' + w x (J w + h_rot) + J_rot sum h_i W_i' n_i``, against the torque the allocator produced (its
  achieved wrench, lagged like the motors).  Both are low-passed over ``residual_filter_s``; a residual
  above ``residual_threshold_N_m`` for ``residual_time_s`` is a fault, isolated to the rotor whose torque
  column (a loss of thrust) and spin axis (the reaction of its unmodelled change of speed) best explain
  it (below).  ``kind`` is then ``thrust-loss``: the residual alone cannot tell
  a stopped rotor from a damaged propeller.  The force rows would need an accelerometer, which the
  onboard loop does not read.
* **Per-rotor loss evidence** (gyro only): a rotor stopped at f_min loses 0.15 N, a torque residual of
  0.02-0.03 N m, below the 0.07 N m the healthy residual reaches in a reversal; so per rotor the thrust loss
  l_i that the residual implies (the fit of r by its torque column and spin axis, the thrust part signed to
  be a loss, 0 if it is a gain) is accumulated as a CUSUM (Page's test, g_i <- max(0, g_i + (l_i - nu) dt)):
  a persistent small loss adds up, the healthy estimates (zero mean, brief) do not.  ``g_i`` above
  ``loss_evidence_N_s`` is a fault.  Either detector names the rotor by the least misfit of the fit, with
  the loss sign, summed over ``isolation_window_s`` before the detection: one tick's fit is ambiguous
  (opposite corners of the cube, 1-8, 2-7, 3-6, 4-5, have antiparallel torque columns and parallel spin
  axes, so with opposite thrust signs a loss of one looks like a loss of the other), the reaction of the
  spin-down over the window is not.  With ESC telemetry read, a
  loss the residual sees on a rotor whose measured speed is off its model is left to the ESC detector,
  which can name the kind; one whose speed follows the model (a damaged propeller) is the residual's.

After a detection the rotor is dropped (omni_allocator.allocation ``dropped_thrust``): it is switched
off and counted at its measured thrust (ESC) or at the thrust of the spin-down eq. 47 at 0 V (residual).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omni_model.params import spec, validate
from omni_model.vehicle import Vehicle

SOURCES = ("esc", "residual")
# How long a loss the residual sees is left to the ESC detector once the rotor's telemetry is off its
# model: the ESC judges a rotor spinning at the back-EMF limit by its speed deficit (a stop there: 46 ms), s.
ESC_GRACE_S = 0.1


@dataclass(frozen=True)
class FaultDetectorParams:
    """Thresholds and times of the two detectors (module docstring)."""

    enabled: bool = spec("run the detector in the rate loop and drop a rotor it names (off: the paper's loop)",
                         "", default=False)
    esc_detection: bool = spec("detect failed rotors from rotor/state (measured against modelled speed); off: "
                               "no telemetry is read, the loop runs on the modelled speeds", "", default=True)
    residual_detection: bool = spec("detect failed rotors from the torque residual (gyro)", "", default=True)
    speed_error_rad_s: float = spec("ESC: |measured - modelled speed| above this counts towards a fault", "rad/s",
                                    10.0, 2000.0, default=80.0)
    speed_error_time_s: float = spec("ESC: how long the speed error must last", "s", 0.0, 1.0, default=0.006)
    motor_time_constant_s: float = spec("the motor loop's time constant tau_mot the speed model uses (Table IV)",
                                        "s", 0.005, 1.0, default=0.032)
    speed_deficit_drift_rad_s: float = spec("ESC: a rotor's speed deficit (modelled minus measured magnitude) is "
                                            "accumulated above this drift (Page's CUSUM, as the residual's loss "
                                            "evidence): a stop at the band edge (178 rad/s) loses speed too slowly "
                                            "for speed_error_rad_s within 50 ms", "rad/s", 0.0, 2000.0,
                                            default=30.0)
    speed_deficit_evidence_rad: float = spec("ESC: accumulated speed deficit above the drift that is a stop. "
                                             "Measured, profile paper: healthy figure8, flip-x and hover-attitudes "
                                             "seeds 0-4 reach 0.134 rad; a stop at 5 s of figure8 is named in "
                                             "0.016-0.046 s", "rad", 1e-3, 100.0, default=0.25)
    reversal_acceleration_rad_s2: float = spec("the ESC's open-loop commutation acceleration the speed model "
                                               "ramps a reversal with below min_closed_loop_speed (§III-B)",
                                               "rad/s^2", 100.0, 1e5, default=1500.0)
    reversal_timeout_s: float = spec("ESC: a commanded reversal the measured direction has not followed within "
                                     "this is a no-reverse fault (braking plus the open-loop band: 0.36 s "
                                     "from hover speed in the plant)", "s", 0.1, 10.0, default=0.6)
    residual_threshold_N_m: float = spec("residual: filtered torque residual norm above this counts towards a "
                                         "fault", "N m", 0.01, 10.0, default=0.1)
    residual_time_s: float = spec("residual: how long the residual must last", "s", 0.0, 1.0, default=0.02)
    residual_filter_s: float = spec("residual: time constant of the low-pass on both torques", "s", 0.002, 1.0,
                                    default=0.02)
    loss_drift_N: float = spec("residual, per rotor: the thrust loss estimate is accumulated above this drift "
                               "(Page's CUSUM; a rotor stopped at f_min loses 0.15 N)", "N", 0.0, 10.0,
                               default=0.08)
    loss_evidence_N_s: float = spec("residual, per rotor: accumulated loss above the drift that is a fault. "
                                    "Measured, profile paper: healthy figure8 and hover-attitudes seeds 0-4 (120 s "
                                    "each) reach 0.009 N s; a stop at 5 s of figure8 is named in 0.028-0.06 s, of "
                                    "rotors 2 and 7 (at f_min) in 0.23 s", "N s", 1e-4, 10.0, default=0.018)
    isolation_window_s: float = spec("residual: the rotor named is the one whose signature fits the residual best "
                                     "summed over this window before the detection", "s", 0.002, 1.0,
                                     default=0.05)

    def __post_init__(self) -> None:
        validate(self, "fault.")


@dataclass
class FaultReport:
    """A detected fault: rotor (1-based), kind, source ('esc' or 'residual'), time detected (s)."""

    rotor: int
    kind: str
    source: str
    time_s: float


class FaultDetector:
    """The two detectors of the module docstring; :meth:`update` once per rate-loop tick."""

    def __init__(self, vehicle: Vehicle, params: FaultDetectorParams | None = None,
                 torque_efficacy: float = 1.0) -> None:
        self.vehicle = vehicle
        self.params = params or FaultDetectorParams()
        n = vehicle.rotor_count
        self._n = n
        self._cf = float(vehicle.rotor.thrust_coefficient)
        self._w_lim = float(vehicle.motor.min_closed_loop_speed_rad_s)
        self._delay = float(vehicle.motor.delay_s)
        self._gain = float(vehicle.motor.voltage_gain)
        self._u_max = float(vehicle.motor.battery_voltage_V)
        self._cu = (float(vehicle.motor.cu2), float(vehicle.motor.cu1), float(vehicle.motor.cu0))
        self._j = np.array(vehicle.body.inertia_diag_kg_m2, dtype=float)
        self._spin = vehicle.rotor.inertia_kg_m2 * (vehicle.geometry.normals.T * vehicle.geometry.handedness)
        self._torque_cols = np.array(vehicle.wrench_map, dtype=float)[3:] * float(torque_efficacy)
        # Per rotor the least-squares map from a residual to (thrust change, spin-axis coefficient) of its
        # signature [c_i, J_rot h_i n_i], and the spin axis alone for a fit whose thrust part is not a loss.
        self._signature = np.stack([np.column_stack((self._torque_cols[:, i], self._spin[:, i])) for i in range(n)])
        self._signature_pinv = np.stack([np.linalg.pinv(b) for b in self._signature])
        self._spin_unit = (self._spin / np.sum(self._spin * self._spin, axis=0)).T
        self.reset()

    def reset(self) -> None:
        n = self._n
        self.report: FaultReport | None = None
        self._model: np.ndarray | None = None      # modelled speeds, rad/s
        self._pending: list[np.ndarray] = []        # commands inside the motor delay
        self._over = np.zeros(n)                    # time the speed error has lasted, s
        self._deficit = np.zeros(n)                 # per-rotor CUSUM of the speed deficit, rad
        self._reversal_since = np.full(n, math.nan)  # when the commanded direction last left the measured
        self._reversing = np.zeros(n, dtype=bool)     # measured direction followed a reversal, band not left yet
        self._last_meas: np.ndarray | None = None
        self._omega_prev: np.ndarray | None = None
        self._tau_meas = np.zeros(3)
        self._tau_exp = np.zeros(3)
        self._res_over = 0.0
        self._evidence = np.zeros(n)                # per-rotor CUSUM of the loss estimate, N s
        self._misfits: list[np.ndarray] = []        # per tick, (N,) squared misfit of each rotor's signature
        self._misfit_sum = np.zeros(n)
        self._meas_now: np.ndarray | None = None
        self._left_to_esc_until = -math.inf
        self.residual_N_m = 0.0
        self.max_loss_evidence_N_s = 0.0    # largest per-rotor CUSUM so far (diagnostics), N s
        self.max_speed_error_rad_s = 0.0    # largest judged speed error so far (diagnostics), rad/s
        self.max_speed_deficit_rad = 0.0    # largest per-rotor speed-deficit CUSUM so far (diagnostics), rad
        self.max_residual_N_m = 0.0         # largest filtered residual so far (diagnostics), N m

    @property
    def dropped(self) -> int | None:
        """0-based index of the detected rotor, or None."""
        return None if self.report is None else self.report.rotor - 1

    def model_speeds(self) -> np.ndarray:
        """(N,) rad/s the speeds the model expects now (the commands through the motor model)."""
        return np.array(self._model if self._model is not None else np.zeros(self._n), dtype=float)

    def dropped_thrust(self, speed_meas: np.ndarray | None) -> np.ndarray:
        """(N,) NaN except the detected rotor: its measured thrust (``speed_meas``, telemetry), else that of the
        0 V spin-down model."""
        out = np.full(self._n, math.nan)
        k = self.dropped
        if k is not None:
            if speed_meas is not None:
                w = float(speed_meas[k])
            else:
                w = float(self._model[k]) if self._model is not None else 0.0
            out[k] = self._cf * w * abs(w)
        return out

    def update(self, t: float, dt: float, speed_cmd: np.ndarray, speed_meas: np.ndarray | None,
               omega_meas: np.ndarray, torque_cmd: np.ndarray) -> FaultReport | None:
        """One tick: ``speed_cmd`` (N,) rad/s the commands acting since the last tick, ``speed_meas`` (N,) the
        telemetry (None: none), ``omega_meas`` (3,) the gyro, ``torque_cmd`` (3,) N m the allocator's achieved
        torque for those commands.  Returns the report once a fault is detected (then keeps it)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s; allowed range (0, inf) s")
        p = self.params
        cmd = np.asarray(speed_cmd, dtype=float)
        if self._model is None:
            self._model = cmd.copy() if speed_meas is None else np.asarray(speed_meas, dtype=float).copy()
        previous_model = self._model.copy()
        self._advance_model(cmd, dt)
        if self.report is None and p.esc_detection and speed_meas is not None:
            self._check_esc(t, dt, cmd, np.asarray(speed_meas, dtype=float))
        if speed_meas is not None:
            self._last_meas = np.asarray(speed_meas, dtype=float).copy()
        self._meas_now = None if speed_meas is None or not p.esc_detection else self._last_meas
        self._residual(t, dt, np.asarray(omega_meas, dtype=float), np.asarray(torque_cmd, dtype=float),
                       previous_model)
        return self.report

    # -- the speed model (eq. 80-83 as a first-order lag after the motor delay) --
    def _advance_model(self, cmd: np.ndarray, dt: float) -> None:
        self._pending.append(cmd.copy())
        delay_ticks = int(round(self._delay / dt))
        while len(self._pending) > delay_ticks + 1:
            self._pending.pop(0)
        acting = self._pending[0]
        decay = math.exp(-dt / self.params.motor_time_constant_s)
        model = self._model
        k = self.dropped
        cu2, cu1, cu0 = self._cu
        for i in range(self._n):
            if i == k:
                model[i] = self._spin_down(model[i], dt)
                continue
            c = acting[i]
            w = model[i]
            if c == 0.0:
                model[i] = self._spin_down(w, dt)
            elif c * w < 0.0 or abs(w) < self._w_lim:
                # A reversal (§III-B, as the ESC does it): brake at 0 V down to the back-EMF limit, then
                # commutate open loop at a constant acceleration up to the limit in the new direction.
                if c * w < 0.0 and abs(w) > self._w_lim:
                    model[i] = self._spin_down(w, dt)
                    if abs(model[i]) < self._w_lim:
                        model[i] = math.copysign(self._w_lim, w)
                else:
                    d = 1.0 if c > 0.0 else -1.0
                    s = d * w + self.params.reversal_acceleration_rad_s2 * dt   # speed in the new direction
                    model[i] = d * min(s, self._w_lim)
            else:
                # The first-order lag, within what the motor can do: eq. 47 at the battery voltage when
                # speeding up, at 0 V when slowing down.
                target = math.copysign(max(abs(c), self._w_lim), c)
                s = abs(w)
                lag = abs(target + (w - target) * decay)
                u_bar = (cu2 * s + cu1) * s + cu0
                lag = min(lag, s + dt * self._gain * (self._u_max - u_bar))
                lag = max(lag, s - dt * self._gain * u_bar)
                model[i] = math.copysign(lag, c)

    def _spin_down(self, w: float, dt: float) -> float:
        """Eq. 47 at 0 V: W' = -G u_bar(|W|), to rest."""
        cu2, cu1, cu0 = self._cu
        s = abs(w)
        s = max(0.0, s - dt * self._gain * ((cu2 * s + cu1) * s + cu0))
        return math.copysign(s, w)

    def _check_esc(self, t: float, dt: float, cmd: np.ndarray, meas: np.ndarray) -> None:
        p = self.params
        for i in range(self._n):
            c, w, m = cmd[i], meas[i], self._model[i]
            if c * w < 0.0 or (c != 0.0 and w == 0.0 and not math.isnan(self._reversal_since[i])):
                if math.isnan(self._reversal_since[i]):
                    self._reversal_since[i] = t
                if t - self._reversal_since[i] > p.reversal_timeout_s:
                    self.report = FaultReport(i + 1, "no-reverse", "esc", t)
                    return
                self._over[i] = 0.0
                self._deficit[i] = 0.0
                self._reversing[i] = True
                continue
            self._reversal_since[i] = math.nan
            if self._reversing[i]:
                # Turned to the commanded direction, the rotor commutates open loop up to the band edge
                # (§III-B); past it the ESC's loop is closed again.  The model's ramp is a guess at the
                # ESC's timing (14 ms off in a hover-attitudes reversal, then 94 rad/s apart while both
                # sped up: a "stuck" rotor on a healthy flight), so it restarts from the measured speed
                # there instead of judging the difference.
                self._over[i] = 0.0
                self._deficit[i] = 0.0
                if abs(w) > self._w_lim:
                    self._model[i] = w
                    self._reversing[i] = False
                continue
            if m * c < 0.0 or abs(m) <= self._w_lim:
                self._over[i] = 0.0   # the model is still reversing: the band is judged by time
                self._deficit[i] = 0.0
                continue
            # A stop is a speed that keeps falling below the model: its deficit adds up, a healthy
            # transient's (the lag model against the motor's, at most 39 rad/s near the band) does not.
            g = max(0.0, self._deficit[i] + (abs(m) - abs(w) - p.speed_deficit_drift_rad_s) * dt)
            self._deficit[i] = g
            if g > self.max_speed_deficit_rad:
                self.max_speed_deficit_rad = g
            if g >= p.speed_deficit_evidence_rad:   # reached on a tick it grew: |w| < |m| there
                self.report = FaultReport(i + 1, self._speed_fault_kind(i, w, m), "esc", t)
                return
            error = abs(w - m)
            if error > self.max_speed_error_rad_s:
                self.max_speed_error_rad_s = error
            if error > p.speed_error_rad_s:
                self._over[i] += dt
                if self._over[i] >= p.speed_error_time_s - 1e-12:
                    self.report = FaultReport(i + 1, self._speed_fault_kind(i, w, m), "esc", t)
                    return
            else:
                self._over[i] = 0.0

    def _speed_fault_kind(self, i: int, w: float, m: float) -> str:
        """``stop`` for rotor ``i`` losing speed against its model ``m`` (measured ``w`` below it and falling),
        else ``stuck`` (holding a speed it is not commanded)."""
        last = self._last_meas[i] if self._last_meas is not None else w
        return "stop" if abs(w) < abs(m) and abs(w) < abs(last) else "stuck"

    # -- the torque residual (eq. 54 solved for the torque) ------------------------------------------
    def _residual(self, t: float, dt: float, omega: np.ndarray, torque_cmd: np.ndarray,
                  previous_model: np.ndarray) -> None:
        p = self.params
        if self._omega_prev is None:
            self._omega_prev = omega.copy()
            self._tau_exp = self._torque_cols @ (self._cf * self._model * np.abs(self._model))
            self._tau_meas = self._tau_exp.copy()
            return
        omega_dot = (omega - self._omega_prev) / dt
        self._omega_prev = omega.copy()
        momentum = self._spin @ self._model
        reaction = self._spin @ ((self._model - previous_model) / dt)
        tau_body = self._j * omega_dot + np.cross(omega, self._j * omega + momentum) + reaction
        # The torque the modelled speeds produce (eq. 15 with the identified efficacy), then the same low-pass.
        mean = 0.5 * (self._model + previous_model)
        produced = self._torque_cols @ (self._cf * mean * np.abs(mean))
        a = 1.0 - math.exp(-dt / p.residual_filter_s)
        self._tau_meas += (tau_body - self._tau_meas) * a
        self._tau_exp += (produced - self._tau_exp) * a
        r = self._tau_meas - self._tau_exp
        self.residual_N_m = float(np.linalg.norm(r))
        if self.report is None and self.residual_N_m > self.max_residual_N_m:
            self.max_residual_N_m = self.residual_N_m
        if self.report is not None:
            return
        misfit, loss = self._fit_signatures(r, self._model)
        self._misfits.append(misfit)
        self._misfit_sum += misfit
        window = max(1, int(round(p.isolation_window_s / dt)))
        while len(self._misfits) > window:
            self._misfit_sum -= self._misfits.pop(0)
        # Page's CUSUM per rotor on the implied thrust loss (module docstring).
        self._evidence = np.maximum(0.0, self._evidence + (loss - p.loss_drift_N) * dt)
        evidence = float(self._evidence.max())
        self.max_loss_evidence_N_s = max(self.max_loss_evidence_N_s, evidence)
        if not p.residual_detection:
            return
        if self.residual_N_m > p.residual_threshold_N_m:
            self._res_over += dt
            if self._res_over >= p.residual_time_s - 1e-12:
                self.report = FaultReport(self._isolate_window() + 1, "thrust-loss", "residual", t)
                return
        else:
            self._res_over = 0.0
        if evidence > p.loss_evidence_N_s and t >= self._left_to_esc_until:
            rotor = self._isolate_window()
            meas = self._meas_now
            if meas is not None and abs(meas[rotor] - self._model[rotor]) > 0.25 * p.speed_error_rad_s:
                # The ESC detector sees this rotor's speed off its model: it names the kind.  The evidence
                # stays quiet meanwhile, so that it does not name another rotor of a similar signature
                # (measured: a stop of rotor 2 at f_min, judged by the ESC after 76 ms, was named 1).
                self._left_to_esc_until = t + ESC_GRACE_S
                return
            self.report = FaultReport(rotor + 1, "thrust-loss", "residual", t)

    def _fit_signatures(self, residual: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per rotor: the squared misfit of ``residual`` by its signature (thrust column and spin axis, the
        thrust part a loss: opposite in sign to the rotor's thrust, sgn of ``speeds``; else the spin axis
        alone) and the thrust loss N that fit implies (0 if none)."""
        coef = self._signature_pinv @ residual                     # (N, 2)
        sign = np.where(speeds >= 0.0, 1.0, -1.0)
        is_loss = coef[:, 0] * sign < 0.0
        full = residual[None, :] - np.einsum("nij,nj->ni", self._signature, coef)
        spin_only = residual[None, :] - (self._spin_unit @ residual)[:, None] * self._spin.T
        misfit = np.where(is_loss, np.sum(full * full, axis=1), np.sum(spin_only * spin_only, axis=1))
        return misfit, np.where(is_loss, -coef[:, 0] * sign, 0.0)

    def _isolate_window(self) -> int:
        """0-based rotor of the least misfit summed over the isolation window."""
        return int(np.argmin(self._misfit_sum))
