"""Child processes for the tests: stopping one the way a user's Ctrl-C does, and running a script in a
fresh interpreter to read the floats it prints."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def interrupt_and_wait(process: subprocess.Popen, timeout_s: float = 20.0) -> str:
    """SIGINT, then its output once it has exited (killed if it has not within ``timeout_s``)."""
    process.send_signal(signal.SIGINT)
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
    return output or ""


def printed_floats(code: str, env_extra: dict, timeout_s: float = 300.0) -> tuple[str, list[float], str]:
    """Run ``code`` in a fresh interpreter at the repository root (its PYTHONPATH, ``env_extra`` added) and
    read its last two printed lines: a word (the kind of kernel it ran) and a list of float reprs.  Also
    its stderr."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **env_extra)
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=timeout_s)
    assert result.returncode == 0, result.stderr
    kind, values = result.stdout.splitlines()[-2:]
    return kind, eval(values), result.stderr  # noqa: S307 -- a list of float reprs the script printed
