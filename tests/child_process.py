"""Stopping a child process the way a user's Ctrl-C does, for the tests that start one."""

from __future__ import annotations

import signal
import subprocess


def interrupt_and_wait(process: subprocess.Popen, timeout_s: float = 20.0) -> str:
    """SIGINT, then its output once it has exited (killed if it has not within ``timeout_s``)."""
    process.send_signal(signal.SIGINT)
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
    return output or ""
