"""Rotor faults: what can go wrong with one rotor, as the plant simulates it and the rate loop names it.

A fault is a :class:`RotorFault`: the rotor (1-based, as the paper numbers them), its kind, a value
and the time it starts.  The kinds are those of an ESC, motor or propeller failure:

* ``stop``: the motor no longer drives the rotor; it spins down (eq. 47 at 0 V) and stays at rest;
* ``stuck``: the ESC holds the rotor at the speed of thrust ``value`` N (signed) whatever it is commanded;
* ``efficiency``: the propeller gives ``value`` (0..1) of its modelled thrust and drag torque; the speed
  follows the command, so ESC telemetry shows nothing (only the wrench residual can);
* ``no-reverse``: the ESC can no longer commutate the other way: a command of the other sign runs the
  rotor at its minimum closed-loop speed in the direction it had.

The compact form is ``rotor:N:KIND[=VALUE]@T``, e.g. ``rotor:3:stop@5``, ``rotor:2:stuck=1.5@4``,
``rotor:1:efficiency=0.6@3``, ``rotor:4:no-reverse@2`` (T in s of simulated time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FAULT_KINDS = ("stop", "stuck", "efficiency", "no-reverse")
_NEEDS_VALUE = {"stuck": "thrust in N", "efficiency": "a fraction in (0, 1)"}
SPEC_FORM = "rotor:N:KIND[=VALUE]@T (KIND: stop, stuck=F_N, efficiency=X, no-reverse)"


@dataclass(frozen=True)
class RotorFault:
    """One rotor fault (module docstring).

    rotor: 1-based rotor number (1..rotor_count).
    kind: one of FAULT_KINDS.
    value: stuck thrust in N (signed, |F| <= 1e3) or efficiency in (0, 1); 0 for stop and no-reverse.
    start_s: simulated time the fault starts, s (>= 0).
    """

    rotor: int
    kind: str
    value: float = 0.0
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.rotor, int) or isinstance(self.rotor, bool) or self.rotor < 1:
            raise ValueError(f"fault rotor = {self.rotor!r}; allowed: an integer rotor number >= 1")
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind = {self.kind!r}; allowed: {', '.join(FAULT_KINDS)}")
        if not (isinstance(self.start_s, (int, float)) and math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"fault start = {self.start_s!r} s; allowed range [0, inf) s")
        v = self.value
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"fault value = {v!r}; allowed: a finite number")
        if self.kind == "efficiency" and not 0.0 < v < 1.0:
            raise ValueError(f"efficiency = {v!r}; allowed range (0, 1)")
        if self.kind == "stuck" and not abs(v) <= 1e3:
            raise ValueError(f"stuck thrust = {v!r} N; allowed range [-1000, 1000] N")
        if self.kind in ("stop", "no-reverse") and v != 0.0:
            raise ValueError(f"{self.kind} takes no value, got {v!r}")

    @property
    def index(self) -> int:
        """0-based rotor index."""
        return self.rotor - 1

    def check_rotor_count(self, rotor_count: int) -> None:
        """Raise ValueError unless the rotor exists on a vehicle with ``rotor_count`` rotors."""
        if self.rotor > rotor_count:
            raise ValueError(f"fault rotor = {self.rotor}; allowed range [1, {rotor_count}]")

    def spec_text(self) -> str:
        """The compact form (module docstring) of this fault."""
        value = f"={self.value:g}" if self.kind in _NEEDS_VALUE else ""
        return f"rotor:{self.rotor}:{self.kind}{value}@{self.start_s:g}"


def parse_fault(text: str) -> RotorFault:
    """A RotorFault from its compact form ``rotor:N:KIND[=VALUE]@T``; ValueError naming the bad part."""
    if not isinstance(text, str):
        raise ValueError(f"fault {text!r}: expected a string of the form {SPEC_FORM}")
    body, at, start = text.strip().partition("@")
    if not at:
        raise ValueError(f"fault {text!r}: no start time '@T'; expected {SPEC_FORM}")
    try:
        start_s = float(start)
    except ValueError:
        raise ValueError(f"fault {text!r}: start time {start!r} is not a number of seconds") from None
    parts = body.split(":")
    if len(parts) != 3 or parts[0] != "rotor":
        raise ValueError(f"fault {text!r}: expected {SPEC_FORM}")
    try:
        rotor = int(parts[1])
    except ValueError:
        raise ValueError(f"fault {text!r}: rotor {parts[1]!r} is not an integer rotor number") from None
    kind, eq, value_text = parts[2].partition("=")
    if kind not in FAULT_KINDS:
        raise ValueError(f"fault {text!r}: kind {kind!r}; allowed: {', '.join(FAULT_KINDS)}")
    if kind in _NEEDS_VALUE and not eq:
        raise ValueError(f"fault {text!r}: {kind} needs '={_NEEDS_VALUE[kind]}'")
    if kind not in _NEEDS_VALUE and eq:
        raise ValueError(f"fault {text!r}: {kind} takes no value")
    value = 0.0
    if eq:
        try:
            value = float(value_text)
        except ValueError:
            raise ValueError(f"fault {text!r}: value {value_text!r} is not a number") from None
    return RotorFault(rotor, kind, value, start_s)
