"""The declared uncertainties of a campaign and their samples (ROS-free).

A campaign flies one scenario over ``samples`` draws of the uncertain parameters in
:data:`KNOBS`.  Each is declared as a range of its true value::

    mass_kg=±20%          nominal (the vehicle's 0.892 kg) times 0.8 .. 1.2
    com_m=±0.01           nominal (0) plus -0.01 .. 0.01 m, on each body axis
    efficacy_thrust=0.7..1 the absolute range

either on the command line (``--vary mass_kg=±20%,inertia=±30%``; ``+-`` may stand for ``±``) or
in a YAML file (``mass_kg: ±20%`` or ``mass_kg: [0.7, 1.1]`` per line).

What each parameter does in the flight, and which side knows it: the controllers, observer and
allocator keep the nominal model; the plant flies the drawn one (``omni_harness.runner.VehicleTruth``,
the plant overrides), except for ``f_max_N`` (a limit the allocator is told: both sides) and the
sensor noises (what the sensors do; the observer's gains are fixed anyway).

Sampling (:data:`SAMPLINGS`), over the unit cube and then onto each range: ``uniform`` (independent),
``lhs`` (Latin hypercube, scipy.stats.qmc), ``sobol`` (scrambled Sobol', scipy.stats.qmc), ``normal``
(independent, a normal of mean the range's middle and standard deviation a quarter of its width,
truncated to the range: the range is +-2 sigma).  The design is a pure function of the campaign's
declaration, so a resumed campaign draws the same values for each sample index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

SAMPLINGS = ("uniform", "lhs", "sobol", "normal")
MAX_SAMPLES = 10_000_000


@dataclass(frozen=True)
class Nominal:
    """What a range written relative to nominal (``±20%``) is relative to: the campaign's scenario."""

    mass_kg: float
    f_min_N: float
    f_max_N: float
    thrust_efficacy: float
    torque_efficacy: float
    latency_s: float
    mocap_delay_s: float
    mocap_noise_m: float
    gyro_noise_rad_s: float
    tau_mot_s: float
    tau_mot_int_s: float
    perfect_state: bool


@dataclass(frozen=True)
class Knob:
    """One uncertain parameter: its unit, its nominal value and the values it may take."""

    name: str
    description: str
    unit: str
    nominal: Callable[[Nominal], float]
    bounds: Callable[[Nominal], tuple[float, float]]   # the true values a flight can take (closed)
    axes: tuple[str, ...] = ()                        # per-axis columns (com_x_m ...) drawn independently
    needs_sensors: bool = False                       # meaningless in a perfect-state profile

    def columns(self) -> tuple[str, ...]:
        if not self.axes:
            return (self.name,)
        stem, _, unit = self.name.rpartition("_")
        return tuple(f"{stem}_{axis}_{unit}" for axis in self.axes)


KNOBS: dict[str, Knob] = {k.name: k for k in (
    Knob("mass_kg", "true mass", "kg", lambda n: n.mass_kg, lambda n: (1e-3, 100.0 * n.mass_kg)),
    Knob("inertia", "true / modelled principal moments of inertia (all three)", "",
         lambda n: 1.0, lambda n: (0.05, 10.0)),
    Knob("com_m", "centre of mass from the body origin, each body axis", "m",
         lambda n: 0.0, lambda n: (-0.2, 0.2), axes=("x", "y", "z")),
    Knob("efficacy_thrust", "true thrust efficacy (the allocator keeps the identified value)", "",
         lambda n: n.thrust_efficacy, lambda n: (0.05, 2.0)),
    Knob("efficacy_torque", "true torque efficacy (the allocator keeps the identified value)", "",
         lambda n: n.torque_efficacy, lambda n: (0.05, 2.0)),
    Knob("latency_s", "true pose-capture-to-command latency (the observer predicts by the nominal)", "s",
         lambda n: n.latency_s, lambda n: (n.mocap_delay_s, 1.0), needs_sensors=True),
    Knob("mocap_noise_m", "mocap position noise, std dev per axis", "m",
         lambda n: n.mocap_noise_m, lambda n: (0.0, 1.0), needs_sensors=True),
    Knob("gyro_noise_rad_s", "gyro noise, std dev per axis and sample", "rad/s",
         lambda n: n.gyro_noise_rad_s, lambda n: (0.0, 10.0), needs_sensors=True),
    Knob("tau_mot_s", "motor speed control time constant (plant firmware, Table IV)", "s",
         lambda n: n.tau_mot_s, lambda n: (0.005, n.tau_mot_int_s / 2.0)),
    Knob("f_max_N", "rotor thrust limit f_max (allocator and plant)", "N",
         lambda n: n.f_max_N, lambda n: (n.f_min_N * 1.001 + 1e-6, 1000.0)),
    Knob("wind_N", "constant horizontal force along world x", "N",
         lambda n: 0.0, lambda n: (-1e3, 1e3)),
)}

_RELATIVE = re.compile(r"^(?:±|\+-|\+/-)\s*([0-9.eE+-]+)\s*(%?)$")
_RANGE = re.compile(r"^([-+0-9.eE]+)\s*\.\.\s*([-+0-9.eE]+)$")


@dataclass(frozen=True)
class Uncertainty:
    """One declared uncertainty: a knob and the closed range [low, high] of its true value."""

    name: str
    low: float
    high: float
    text: str = ""     # as declared, for messages and the summary

    def columns(self) -> tuple[str, ...]:
        return KNOBS[self.name].columns()


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{where}: {text!r} is not finite")
    return value


def parse_one(name: str, text: Any, nominal: Nominal) -> Uncertainty:
    """``name`` with its declared range (``±20%``, ``±0.01``, ``0.7..1``, or a [low, high] pair)."""
    if name not in KNOBS:
        raise ValueError(f"--vary {name}: unknown parameter; valid: {', '.join(KNOBS)}")
    knob = KNOBS[name]
    where = f"--vary {name}={text}"
    centre = knob.nominal(nominal)
    if isinstance(text, (list, tuple)):
        if len(text) != 2:
            raise ValueError(f"{where}: expected [low, high]")
        low, high = (_number(str(v), where) for v in text)
    else:
        body = str(text).strip()
        relative = _RELATIVE.match(body)
        span = _RANGE.match(body)
        if relative:
            amount = _number(relative.group(1), where)
            if amount <= 0.0:
                raise ValueError(f"{where}: the half-width must be > 0")
            if relative.group(2):
                if centre == 0.0:
                    raise ValueError(f"{where}: nominal {name} is 0, a percentage of it is empty; give ±VALUE "
                                     f"or LOW..HIGH in {knob.unit or 'its unit'}")
                amount = abs(centre) * amount / 100.0
            low, high = centre - amount, centre + amount
        elif span:
            low, high = _number(span.group(1), where), _number(span.group(2), where)
        else:
            raise ValueError(f"{where}: expected ±X%, ±X or LOW..HIGH")
    if not low < high:
        raise ValueError(f"{where}: low {low:g} must be below high {high:g}")
    lo_ok, hi_ok = knob.bounds(nominal)
    if low < lo_ok or high > hi_ok:
        raise ValueError(f"{where}: {low:g}..{high:g} {knob.unit} leaves the allowed range "
                         f"[{lo_ok:g}, {hi_ok:g}] {knob.unit}".rstrip())
    if knob.needs_sensors and nominal.perfect_state:
        raise ValueError(f"{where}: the profile has perfect state (no sensors, no latency); use --profile paper")
    return Uncertainty(name, float(low), float(high), str(text))


def parse_vary(text: str, nominal: Nominal) -> tuple[Uncertainty, ...]:
    """``--vary``: ``NAME=RANGE,NAME=RANGE`` or the path of a YAML file of ``NAME: RANGE``."""
    stripped = text.strip()
    if stripped.endswith((".yaml", ".yml")) or Path(stripped).is_file():
        return parse_yaml(Path(stripped), nominal)
    items: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in stripped.split(","))):
        name, sep, value = item.partition("=")
        if not sep or not value.strip():
            raise ValueError(f"--vary {item!r}: expected NAME=RANGE, e.g. mass_kg=±20%")
        if name.strip() in items:
            raise ValueError(f"--vary {name.strip()}: declared twice")
        items[name.strip()] = value.strip()
    if not items:
        raise ValueError("--vary: no parameter declared; e.g. --vary mass_kg=±20%,latency_s=0.02..0.08")
    return tuple(parse_one(name, value, nominal) for name, value in items.items())


def parse_yaml(path: Path, nominal: Nominal) -> tuple[Uncertainty, ...]:
    import yaml

    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"--vary {path}: no such file") from None
    except yaml.YAMLError as error:
        raise ValueError(f"--vary {path}: not valid YAML: {error}") from None
    if not isinstance(document, dict) or not document:
        raise ValueError(f"--vary {path}: expected a mapping NAME: RANGE (e.g. mass_kg: ±20%)")
    return tuple(parse_one(str(name), value, nominal) for name, value in document.items())


def unit_design(sampling: str, samples: int, dims: int, seed: int) -> np.ndarray:
    """(samples, dims) points of the unit cube, [0, 1), from ``sampling`` (see the module docstring)."""
    if sampling not in SAMPLINGS:
        raise ValueError(f"--sampling {sampling!r}; valid: {', '.join(SAMPLINGS)}")
    if not 1 <= samples <= MAX_SAMPLES:
        raise ValueError(f"--samples {samples}; allowed: 1 .. {MAX_SAMPLES}")
    if sampling in ("uniform", "normal"):
        return np.random.default_rng(seed).random((samples, dims))
    from scipy.stats import qmc

    if sampling == "lhs":
        return qmc.LatinHypercube(d=dims, seed=seed).random(samples)
    import warnings

    sobol = qmc.Sobol(d=dims, scramble=True, seed=seed)
    with warnings.catch_warnings():
        # Sobol' balance holds for powers of two; other counts are still low-discrepancy prefixes.
        warnings.simplefilter("ignore", UserWarning)
        return sobol.random(samples)


def to_values(unit: np.ndarray, lows: np.ndarray, highs: np.ndarray, sampling: str) -> np.ndarray:
    """Unit-cube points onto the ranges: linear, or the +-2 sigma truncated normal for ``normal``."""
    if sampling == "normal":
        from scipy.stats import truncnorm

        unit = (truncnorm.ppf(unit, -2.0, 2.0) + 2.0) / 4.0
    return lows + np.clip(unit, 0.0, 1.0) * (highs - lows)


@dataclass(frozen=True)
class Campaign:
    """A robustness campaign: what is flown, what varies, how it is sampled."""

    scenario: str
    uncertainties: tuple[Uncertainty, ...]
    samples: int
    sampling: str = "lhs"
    seed: int = 0
    law: str | None = None
    profile: str | None = None
    vehicle_file: str | None = None
    duration_s: float | None = None
    vehicle_digest: str = ""     # sha256 of the vehicle file: an edited vehicle is another campaign
    # A flight whose position error exceeds this is stopped and counted as diverged: it has failed
    # anyway, and a vehicle that lost its trajectory saturates, which costs ten times the CPU time.
    abort_position_error_m: float = 1.0
    extra: dict = field(default_factory=dict)   # fixed SimConfig changes: {"gains": {"position_gains": {...}}}

    def __post_init__(self) -> None:
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"--sampling {self.sampling!r}; valid: {', '.join(SAMPLINGS)}")
        if not 1 <= self.samples <= MAX_SAMPLES:
            raise ValueError(f"--samples {self.samples}; allowed: 1 .. {MAX_SAMPLES}")
        if not 0.0 < self.abort_position_error_m <= 100.0:
            raise ValueError(f"--abort-error-m {self.abort_position_error_m:g}; allowed: (0, 100] m")
        names = [u.name for u in self.uncertainties]
        if len(set(names)) != len(names):
            raise ValueError(f"--vary: a parameter declared twice in {', '.join(names)}")

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(c for u in self.uncertainties for c in u.columns())

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["uncertainties"] = [dataclasses.asdict(u) for u in self.uncertainties]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Campaign":
        data = dict(data)
        data["uncertainties"] = tuple(Uncertainty(**u) for u in data["uncertainties"])
        return cls(**data)

    @property
    def key(self) -> str:
        """The campaign's identity: a hash of everything that decides what each sample flies."""
        data = self.to_dict()
        for u in data["uncertainties"]:
            u.pop("text")   # ±20% and 0.7136..1.0704 are the same campaign
        text = json.dumps(data, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def design(self) -> np.ndarray:
        """(samples, columns) true values of every sample, in column order."""
        lows = np.array([u.low for u in self.uncertainties for _ in u.columns()])
        highs = np.array([u.high for u in self.uncertainties for _ in u.columns()])
        if not len(lows):
            return np.zeros((self.samples, 0))
        unit = unit_design(self.sampling, self.samples, len(lows), self.seed)
        return to_values(unit, lows, highs, self.sampling)

    def flight_seed(self, index: int) -> int:
        """The noise seed of sample ``index``: distinct per sample, fixed by the campaign seed."""
        return int(np.random.SeedSequence([self.seed, index]).generate_state(1)[0])
