"""The torque residual's per-rotor signature fit and loss evidence (omni_allocator.fault_detect), ROS-free."""

from __future__ import annotations

import numpy as np
import pytest

from omni_allocator.fault_detect import FaultDetector, FaultDetectorParams
from omni_model import load_vehicle, params_file
from omni_model.params import ParameterError

VEHICLE = load_vehicle(params_file("vehicle.yaml"))
HOVER_SPEED = np.sqrt(VEHICLE.hover_thrust_N / 8 / VEHICLE.rotor.thrust_coefficient)
SPEEDS = HOVER_SPEED * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
DT = 0.002


def _signature(detector: FaultDetector, rotor: int, lost_N: float, reaction: float) -> np.ndarray:
    """The residual a thrust change of -lost_N sgn(f) and a spin-axis term make (module docstring)."""
    sign = 1.0 if SPEEDS[rotor] >= 0.0 else -1.0
    return (detector._torque_cols[:, rotor] * (-lost_N * sign) + detector._spin[:, rotor] * reaction)


@pytest.mark.parametrize("rotor", range(8))
def test_a_loss_fits_its_own_signature_exactly_and_reads_back_its_size(rotor):
    detector = FaultDetector(VEHICLE)
    residual = _signature(detector, rotor, 0.15, 800.0)
    misfit, loss = detector._fit_signatures(residual, SPEEDS)
    assert misfit[rotor] == pytest.approx(0.0, abs=1e-18)
    assert loss[rotor] == pytest.approx(0.15, rel=1e-9)
    # no other rotor fits better; one may fit as well: opposite corners of the cube have antiparallel torque
    # columns and parallel spin axes, so with opposite thrust signs a loss of one is a loss of the other in a
    # single tick (the flights tell them apart over the isolation window)
    assert np.all(misfit >= misfit[rotor] - 1e-18)


def test_a_gain_is_no_loss_and_the_fit_falls_back_to_the_spin_axis():
    detector = FaultDetector(VEHICLE)
    residual = _signature(detector, 2, -0.3, 0.0)      # the rotor gives more than modelled
    misfit, loss = detector._fit_signatures(residual, SPEEDS)
    assert loss[2] == 0.0 and misfit[2] > 0.0


def test_a_small_steady_loss_accumulates_to_a_detection_of_the_right_rotor_and_noise_does_not():
    rng = np.random.default_rng(3)
    p = FaultDetectorParams(enabled=True, esc_detection=False)
    detector = FaultDetector(VEHICLE, p)
    drift, evidence = p.loss_drift_N, p.loss_evidence_N_s
    for k in range(2000):     # 4 s of zero-mean noise in the residual: nothing adds up
        r = rng.normal(0.0, 0.01, 3)
        misfit, loss = detector._fit_signatures(r, SPEEDS)
        detector._evidence = np.maximum(0.0, detector._evidence + (loss - drift) * DT)
    assert detector._evidence.max() < 0.5 * evidence
    # a loss of 0.15 N on rotor 2 (index 1) the noise hides tick by tick: the CUSUM crosses in about
    # evidence / (0.15 - drift) s
    ticks = 0
    while detector._evidence.max() <= evidence:
        r = _signature(detector, 1, 0.15, 0.0) + rng.normal(0.0, 0.01, 3)
        misfit, loss = detector._fit_signatures(r, SPEEDS)
        detector._evidence = np.maximum(0.0, detector._evidence + (loss - drift) * DT)
        ticks += 1
    assert int(np.argmax(detector._evidence)) == 1
    assert ticks * DT == pytest.approx(evidence / (0.15 - drift), rel=0.35)


@pytest.mark.parametrize("name, value", [("loss_drift_N", -0.1), ("loss_evidence_N_s", 0.0),
                                         ("isolation_window_s", 5.0)])
def test_bad_evidence_parameters_are_refused_naming_the_range(name, value):
    with pytest.raises(ParameterError) as error:
        FaultDetectorParams(**{name: value})
    assert name in str(error.value)
