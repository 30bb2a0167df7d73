"""Where the shipped parameter files are, for a checkout and for an installed package."""

from __future__ import annotations

import sys
from pathlib import Path

from omni_model.params import ParameterError


def default_params_dir() -> Path:
    """``params/`` of the checkout (editable install) or ``<prefix>/share/omni_bringup/params``."""
    checkout = Path(__file__).resolve().parents[1] / "params"
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / "omni_bringup" / "params"


def params_file(name: str) -> Path:
    """A shipped params file by name (``vehicle.yaml``) or a path, which must exist."""
    candidate = Path(name)
    if candidate.exists():
        return candidate
    shipped = default_params_dir() / name
    if shipped.exists():
        return shipped
    raise ParameterError(f"params file {name} not found (looked in {default_params_dir()})")


def default_vehicle_file() -> Path:
    return params_file("vehicle.yaml")
