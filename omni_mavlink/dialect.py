"""The project's MAVLink dialect, generated with pymavlink's mavgen at first import.

``dialect/omni.xml`` declares the messages the bridge and the endpoint use, with the upstream
(mavlink/mavlink common.xml) field names, types and extension fields -- in particular
``SET_ATTITUDE_TARGET.thrust_body``, which pymavlink 2.4.50's shipped dialects lack.

Generation happens at import time into a cache directory, never into the source tree:
``$OMNI_MAVLINK_CACHE`` if set, else ``$XDG_CACHE_HOME/omni_mavlink`` (``~/.cache/omni_mavlink``),
falling back to the system temp dir when that is not writable.  The file name carries a hash of the
XML and of the pymavlink version, so an edit of the XML or an upgrade regenerates it (about 20 ms).
Nothing is committed that must be kept in sync by hand.

MAVLink 2 only: the generated module is the v2.0 wire protocol, and :func:`new_mavlink` returns a
``MAVLink`` object that parses robustly (bad frames become ``BAD_DATA`` messages that callers count).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType

XML_PATH = Path(__file__).resolve().parent / "dialect" / "omni.xml"
MODULE_NAME = "omni_mavlink_dialect"

_lock = threading.Lock()
_module: ModuleType | None = None


def _cache_dirs() -> list[Path]:
    dirs = []
    if os.environ.get("OMNI_MAVLINK_CACHE"):
        dirs.append(Path(os.environ["OMNI_MAVLINK_CACHE"]))
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    dirs.append(Path(base) / "omni_mavlink")
    dirs.append(Path(tempfile.gettempdir()) / f"omni_mavlink-{os.getuid()}")
    return dirs


def _generate(xml: Path, target: Path) -> None:
    from pymavlink.generator import mavgen

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(f".{os.getpid()}.tmp.py")
    opts = mavgen.Opts(output=str(tmp), wire_protocol="2.0", language="Python3", validate=False)
    # mavgen reports progress on stdout; keep the nodes' stdout clean.
    with contextlib.redirect_stdout(io.StringIO()) as log:
        ok = mavgen.mavgen(opts, [str(xml)])
    if not ok or not tmp.exists():
        raise RuntimeError(f"mavgen failed for {xml}: {log.getvalue()[-2000:]}")
    os.replace(tmp, target)  # atomic: concurrent processes never import half a file


def module_path() -> Path:
    """Where the generated module lives (generating it if needed)."""
    import pymavlink

    version = getattr(pymavlink, "__version__", "") or _pymavlink_version()
    digest = hashlib.sha256(XML_PATH.read_bytes() + version.encode()).hexdigest()[:16]
    errors = []
    for directory in _cache_dirs():
        target = directory / f"omni_{digest}.py"
        if target.exists():
            return target
        try:
            _generate(XML_PATH, target)
            return target
        except OSError as error:
            errors.append(f"{directory}: {error}")
    raise RuntimeError("cannot write the generated MAVLink dialect anywhere: " + "; ".join(errors))


def _pymavlink_version() -> str:
    try:
        from importlib.metadata import version

        return version("pymavlink")
    except Exception:  # pragma: no cover - metadata missing in odd installs
        return "unknown"


def load() -> ModuleType:
    """The generated dialect module (cached per process)."""
    global _module
    with _lock:
        if _module is None:
            path = module_path()
            spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            sys.modules[MODULE_NAME] = module
            spec.loader.exec_module(module)
            _module = module
        return _module


def new_mavlink(system_id: int, component_id: int) -> "object":
    """A MAVLink 2 protocol object of the dialect that never raises on bad input."""
    mod = load()
    mav = mod.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True  # bad frames come back as MAVLink_bad_data: counted, not raised
    return mav
