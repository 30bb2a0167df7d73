"""Simulated sensors: motion capture poses (§VI-A, 200 Hz) and the on-board gyro (§III-C, 1 kHz).

Both are deterministic given their ``numpy.random.Generator`` (pass
``np.random.default_rng(seed)``); with zero noise they draw nothing.

* :class:`MocapSensor` captures the true pose every ``1/rate_hz`` s, adds Gaussian
  position noise (per axis, m) and attitude noise (a rotation vector with
  Gaussian components, rad, applied in the body frame), and releases each
  sample ``delay_s`` after its capture.  A :class:`MocapSample` carries its
  capture time, which the observer uses to place it in the past.  Optional
  dropout windows (capture times inside them are lost) model occlusions.
* :class:`Gyro` returns the body angular velocity plus a constant bias and
  white Gaussian noise, quantised to ``resolution_rad_s`` (MPU-9250:
  1.06e-3 rad/s).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from omni_model.params import from_mapping, spec, validate


@dataclass(frozen=True)
class MocapParams:
    """Motion capture (§VI-A: 200 Hz)."""

    rate_hz: float = spec("pose capture rate", "Hz", 0.0, 10000.0, exclusive_minimum=True, default=200.0)
    position_noise_m: float = spec("standard deviation of the position noise per axis", "m", 0.0, 1.0,
                                   default=0.0)
    attitude_noise_rad: float = spec("standard deviation of the attitude noise per axis (rotation vector)",
                                     "rad", 0.0, 1.0, default=0.0)
    delay_s: float = spec("time from capture to delivery of a pose", "s", 0.0, 1.0, default=0.0)

    def __post_init__(self) -> None:
        validate(self, "mocap.")


@dataclass(frozen=True)
class GyroParams:
    """On-board rate gyro (§III-C: MPU-9250 sampled at 1 kHz)."""

    rate_hz: float = spec("sample rate", "Hz", 0.0, 100000.0, exclusive_minimum=True, default=1000.0)
    noise_rad_s: float = spec("standard deviation of the white noise per axis", "rad/s", 0.0, 10.0, default=0.0)
    bias_rad_s: tuple[float, float, float] = spec("constant bias per axis", "rad/s", -10.0, 10.0, length=3,
                                                  default=(0.0, 0.0, 0.0))
    resolution_rad_s: float = spec("quantisation step (0: none; MPU-9250 1.06e-3)", "rad/s", 0.0, 1.0,
                                   default=0.0)

    def __post_init__(self) -> None:
        validate(self, "gyro.")


def load_sensor_params(path: str | Path, node: str = "plant") -> tuple[MocapParams, GyroParams]:
    """The ``mocap:`` and ``gyro:`` sections of a params file (``params/sim.yaml`` layout)."""
    from omni_sim.plant import _ros_parameters

    params = _ros_parameters(path, node)
    mocap = from_mapping(MocapParams, params.get("mocap") or {}, f"{path}: mocap: ")
    gyro = from_mapping(GyroParams, params.get("gyro") or {}, f"{path}: gyro: ")
    return mocap, gyro


@dataclass(frozen=True)
class MocapSample:
    """One pose: ``capture_time_s`` (s), ``position_m`` (3,) world, ``quaternion`` (w, x, y, z) body -> world."""

    capture_time_s: float
    position_m: np.ndarray
    quaternion: np.ndarray


class MocapSensor:
    """200 Hz pose capture with noise, delay and dropouts (module docstring)."""

    def __init__(self, rate_hz: float = 200.0, position_noise_m: float = 0.0, attitude_noise_rad: float = 0.0,
                 delay_s: float = 0.0, rng: np.random.Generator | None = None,
                 dropouts: Sequence[tuple[float, float]] = ()) -> None:
        self.params = MocapParams(rate_hz, position_noise_m, attitude_noise_rad, delay_s)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        for start, end in dropouts:
            if not (math.isfinite(start) and math.isfinite(end) and end >= start):
                raise ValueError(f"dropout ({start}, {end}) s; allowed: finite start <= end")
        self.dropouts = tuple((float(a), float(b)) for a, b in dropouts)
        self._period = 1.0 / rate_hz
        self._next_capture: float | None = None
        self._pending: deque[MocapSample] = deque()

    @classmethod
    def from_params(cls, params: MocapParams, rng: np.random.Generator | None = None,
                    dropouts: Sequence[tuple[float, float]] = ()) -> "MocapSensor":
        return cls(params.rate_hz, params.position_noise_m, params.attitude_noise_rad, params.delay_s, rng,
                   dropouts)

    def measure(self, t: float, position_m: np.ndarray, quaternion: np.ndarray) -> MocapSample:
        """A noisy sample of the given true pose, captured at ``t`` (no scheduling, no delay).

        Float arithmetic rather than numpy on 3- and 4-vectors (4x cheaper at 200 Hz); one
        draw of standard normals for both noises, the same stream as two ``normal`` calls.
        """
        px, py, pz = np.asarray(position_m, dtype=float).tolist()
        q0, q1, q2, q3 = np.asarray(quaternion, dtype=float).tolist()
        sp = self.params.position_noise_m
        sa = self.params.attitude_noise_rad
        if sp > 0.0 or sa > 0.0:
            z = self.rng.standard_normal(6 if sp > 0.0 and sa > 0.0 else 3).tolist()
            if sp > 0.0:
                px += sp * z[0]
                py += sp * z[1]
                pz += sp * z[2]
                z = z[3:]
            if sa > 0.0:
                # q (x) exp(r): the noise is a rotation vector r in the body frame (quat_exp)
                rx, ry, rz = sa * z[0], sa * z[1], sa * z[2]
                angle = math.sqrt(rx * rx + ry * ry + rz * rz)
                if angle < 1e-12:
                    e0, e1, e2, e3 = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
                else:
                    k = math.sin(0.5 * angle) / angle
                    e0, e1, e2, e3 = math.cos(0.5 * angle), k * rx, k * ry, k * rz
                q0, q1, q2, q3 = (q0 * e0 - q1 * e1 - q2 * e2 - q3 * e3,
                                  q0 * e1 + q1 * e0 + q2 * e3 - q3 * e2,
                                  q0 * e2 - q1 * e3 + q2 * e0 + q3 * e1,
                                  q0 * e3 + q1 * e2 - q2 * e1 + q3 * e0)
        k = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        return MocapSample(float(t), np.array((px, py, pz)), np.array((q0 * k, q1 * k, q2 * k, q3 * k)))

    def _dropped(self, t: float) -> bool:
        return any(start <= t < end for start, end in self.dropouts)

    def poll(self, t: float, position_m: np.ndarray, quaternion: np.ndarray) -> list[MocapSample]:
        """Call with the true pose at time ``t`` (at least at the capture rate); returns the samples delivered by ``t``.

        A capture is due when ``t`` reaches the next multiple of the period; it is
        taken from the pose passed now (so call at a rate well above ``rate_hz``,
        e.g. every plant step) and delivered once ``t >= capture + delay_s``.
        """
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s; allowed: finite")
        if self._next_capture is None:
            self._next_capture = t
        if t >= self._next_capture - 1e-9:
            if not (self.dropouts and self._dropped(t)):
                self._pending.append(self.measure(t, position_m, quaternion))
            missed = math.floor((t - self._next_capture) / self._period + 1e-9)
            self._next_capture += (missed + 1) * self._period
        delivered = []
        while self._pending and self._pending[0].capture_time_s + self.params.delay_s <= t + 1e-9:
            delivered.append(self._pending.popleft())
        return delivered


class BufferedNormals:
    """Standard normals of ``rng`` drawn in blocks and handed out in order (``standard_normal(size)``).

    Sensors sharing one Generator draw only standard normals (MocapSensor.measure, Gyro.measure),
    so serving them from a block gives each the very numbers it would have drawn itself, in the
    same order, for a fraction of a Generator call's cost (a call per sample dominated the gyro
    at 500 Hz).  Pass it as the sensors' ``rng``; valid only while nothing else draws from
    ``rng`` (the block runs ahead of what was handed out).
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        if block < 1:
            raise ValueError(f"block = {block!r}; allowed: an integer >= 1")
        self.rng = rng
        self._block = int(block)
        self._buffer = rng.standard_normal(self._block)
        self._next = 0

    def reserve(self, size: int) -> None:
        """Make sure the block holds the next ``size`` normals (refilled as :meth:`standard_normal` would).

        For the compiled onboard segment (omni_harness._segment), which reads the gyro's normals from
        the block at ``_next`` itself: the stream is the Generator's, whatever the block size.
        """
        start = self._next
        if start + size > self._buffer.size:
            self._buffer = np.concatenate((self._buffer[start:], self.rng.standard_normal(max(self._block, size))))
            self._next = 0

    def standard_normal(self, size: int) -> np.ndarray:
        """The next ``size`` standard normals (a view of the block; blocks are never rewritten)."""
        start = self._next
        end = start + size
        if end > self._buffer.size:
            self._buffer = np.concatenate((self._buffer[start:], self.rng.standard_normal(max(self._block, size))))
            start, end = 0, size
        self._next = end
        return self._buffer[start:end]


class Gyro:
    """Body angular velocity with bias, white noise and quantisation (module docstring)."""

    def __init__(self, rate_hz: float = 1000.0, noise_rad_s: float = 0.0,
                 bias: Sequence[float] = (0.0, 0.0, 0.0), rng: np.random.Generator | None = None,
                 resolution_rad_s: float = 0.0) -> None:
        self.params = GyroParams(rate_hz, noise_rad_s, tuple(float(b) for b in bias), resolution_rad_s)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._bias = np.array(self.params.bias_rad_s)
        self._noise = self.params.noise_rad_s
        self._resolution = self.params.resolution_rad_s
        self._period = 1.0 / rate_hz
        self._next: float | None = None

    @classmethod
    def from_params(cls, params: GyroParams, rng: np.random.Generator | None = None) -> "Gyro":
        return cls(params.rate_hz, params.noise_rad_s, params.bias_rad_s, rng, params.resolution_rad_s)

    def measure(self, angular_velocity_rad_s: np.ndarray) -> np.ndarray:
        """One reading (3,) rad/s of the true body rate."""
        reading = np.asarray(angular_velocity_rad_s, dtype=float) + self._bias
        if self._noise > 0.0:
            reading += self._noise * self.rng.standard_normal(3)  # = rng.normal(0, noise, 3), cheaper
        step = self._resolution
        if step > 0.0:
            reading = np.round(reading / step) * step
        return reading

    def poll(self, t: float, angular_velocity_rad_s: np.ndarray) -> np.ndarray | None:
        """A reading if one is due at ``t`` (every ``1/rate_hz`` s), else None."""
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s; allowed: finite")
        if self._next is None:
            self._next = t
        if t < self._next - 1e-9:
            return None
        missed = math.floor((t - self._next) / self._period + 1e-9)
        self._next += (missed + 1) * self._period
        return self.measure(angular_velocity_rad_s)


__all__ = ["BufferedNormals", "Gyro", "GyroParams", "MocapParams", "MocapSample", "MocapSensor", "load_sensor_params"]
