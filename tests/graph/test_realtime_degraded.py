"""Realtime that holds or says so: a rate loop kept from running is DEGRADED, holds, and `omni fly` fails.

The rate loop's process is stopped and continued (SIGSTOP 40 ms / SIGCONT 5 ms, a loop that gets
a ninth of the wall time, as under a CPU hog of higher priority) from a known moment of a
realtime hover.  Required: DEGRADED on rate_loop/status within 0.5 s of the start of the
starvation (the default deadline window is 1 s at 0.8 of 500 Hz: a loop whose on-time rate
drops to r falls below 400 Hz after 0.2 / (1 - r / 500) s, 0.25 s at 100 Hz), the safe hold reported, the flight not counted as a success
(``flight_ok`` False; `omni fly` exits with EXIT_FLIGHT_FAILED) -- and, once the loop runs
again, its rate comes back.  (On a machine too loaded to run the offboard nodes the loop may be
DEGRADED earlier for its late offboard commands: that is a verdict too, and the checks here
look at the loop's own rate.)  A flight whose loop was already below the threshold in the
0.5 s before the starvation -- the machine's load, not the starvation -- cannot tell detection
from that, and is flown again (up to ATTEMPTS flights; every attempt's rates are in the failure).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from omni_ros import convert, topics
from omni_bringup.cmd_fly import EXIT_FLIGHT_FAILED, fly
from diagnostics_reader import DiagnosticsReader

pytestmark = pytest.mark.graph

STOP_S, RUN_S = 0.040, 0.005
STARVE_AFTER_S = 2.0   # after the flight's start: the deadline window (1 s) is full by then
STARVE_FOR_S = 2.5
FLIGHT_S = 8.0
# Detection budget: the required 0.5 s, plus the 10 Hz status period the verdict may wait for and
# the time the supervisor's line takes to arrive (both measured against the plant's start line).
DETECTION_S = 0.5 + 0.1 + 0.1


def _starve(pid: int, marks: dict) -> None:
    # This thread's own timing must hold on a loaded machine: real-time priority above the rate
    # loop's where the OS permits (otherwise a busy machine softens the starvation it applies).
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    except (OSError, AttributeError):
        pass
    while "plant_start_wall" not in marks:  # the flight's start (the plant's realtime loop)
        time.sleep(0.01)
    time.sleep(max(0.0, marks["plant_start_wall"] + STARVE_AFTER_S - time.monotonic()))
    marks["starve_wall"] = time.monotonic()
    try:
        while time.monotonic() - marks["starve_wall"] < STARVE_FOR_S:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(STOP_S)
            os.kill(pid, signal.SIGCONT)
            time.sleep(RUN_S)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass


class _Lines:
    """The graph's output: when the plant's realtime loop started (wall time), what the rate loop said."""

    def __init__(self, marks: dict) -> None:
        self.marks = marks
        self.lines: list[str] = []

    def write(self, text: str) -> None:
        if "realtime started" in text:
            self.marks.setdefault("plant_start_wall", time.monotonic())
        self.lines.append(text)

    def flush(self) -> None:
        pass


THRESHOLD_HZ = 0.8 * topics.RATE_LOOP_HZ  # deadline.min_rate_fraction x 500 Hz
ATTEMPTS = 3  # flights until one where the loop held its rate before the starvation


def _starved_flight():
    """One realtime hover starved from STARVE_AFTER_S: (summary, marks, /diagnostics seen, output lines, rate before it).

    The rate before is the loop's on-time rate in the 0.5 s before the starvation: on a machine too
    loaded to hold it (seen at 347-379 Hz under another suite's load) the verdict that follows is
    not the starvation's, and the flight says nothing about detection.
    """
    from omni_bringup.graph import free_domain_id

    marks: dict = {}
    domain = free_domain_id()
    diagnostics = DiagnosticsReader(domain)

    def on_up(graph) -> None:
        threading.Thread(target=_starve, args=(graph.pid_of("rate_loop"), marks), daemon=True).start()

    out = _Lines(marks)
    try:
        s = fly("hover", duration_s=FLIGHT_S, time_mode="realtime", timeout_s=180, on_up=on_up, output=out,
                domain_id=domain)
    finally:
        diagnostics.close()
    starve_sim_s = marks["starve_wall"] - marks["plant_start_wall"]  # realtime: sim time = wall time
    before = [(round(convert.time_s(m.header.stamp), 2), m.rate_hz) for m in s["_messages"]["rate_loop/status"]
              if starve_sim_s - 0.5 <= convert.time_s(m.header.stamp) < starve_sim_s - 0.05]
    return s, marks, diagnostics.seen, out.lines, before


def test_a_starved_rate_loop_reports_degraded_in_time_holds_and_the_flight_fails():
    from diagnostic_msgs.msg import DiagnosticStatus

    tried = []
    for _ in range(ATTEMPTS):
        s, marks, seen, lines, before = _starved_flight()
        tried.append(before)
        if before and all(rate >= THRESHOLD_HZ for _, rate in before):
            break
    # Just before the starvation the loop kept its rate: the verdict is the starvation's (on a very
    # loaded machine the start-up second may dip below, and is not what is tested here).
    assert before and all(rate >= THRESHOLD_HZ for _, rate in before), tried
    assert s["node_exits"] is None, s["node_exits"]
    # /diagnostics (the ROS convention): ERROR with the DEGRADED verdict, OK otherwise.
    levels = {level for level, _ in seen}
    assert any(level == int.from_bytes(DiagnosticStatus.ERROR, "little") and message.startswith("DEGRADED")
               for level, message in seen), seen[:20]
    assert int.from_bytes(DiagnosticStatus.OK, "little") in levels, seen[:20]
    r = s["rate_loop"]
    starve_sim_s = marks["starve_wall"] - marks["plant_start_wall"]
    status = [(convert.time_s(m.header.stamp), m) for m in s["_messages"]["rate_loop/status"]]
    threshold = THRESHOLD_HZ
    # The loop's own verdict: its on-time rate below the threshold, DEGRADED, in safe hold -- within
    # the detection budget of the start of the starvation.
    low = [t for t, m in status if t >= starve_sim_s - 0.1 and m.rate_hz < threshold and m.degraded and m.safe_hold]
    assert low, [(round(t, 2), m.rate_hz, m.degraded) for t, m in status]
    assert low[0] - starve_sim_s <= DETECTION_S, (low[0], starve_sim_s, [
        (round(t, 2), m.rate_hz, m.degraded) for t, m in status if starve_sim_s - 0.3 <= t <= low[0]])
    assert r["degraded"] and r["safe_hold"], r
    assert r["first_degraded_t_s"] <= low[0]
    assert r["rate_hz_p1"] < threshold, r  # the summary's worst rate shows the starvation
    # Wall time DEGRADED: at least most of the starvation; at most the flight plus the status messages
    # the loop still sends while the graph is stopped after the end (fly() waits 0.5 s).
    assert 0.5 < r["degraded_s"] <= FLIGHT_S + 1.0, r
    # The loop runs again after the starvation: its on-time rate comes back to the nominal rate.
    after = [m.rate_hz for t, m in status if t > starve_sim_s + STARVE_FOR_S + 1.5]
    assert after and max(after) >= threshold, after
    assert any("DEGRADED: " in line for line in lines)  # the rate loop's log line (the first verdict)
    assert s["flight_ok"] is False
    assert s["degraded_s"] == r["degraded_s"] and s["safe_hold"] is True


def test_omni_fly_prints_degraded_and_exits_non_zero():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "omni_bringup.cli", "fly", "hover", "--time", "realtime",
                             "--duration", str(FLIGHT_S)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    marks: dict = {}
    lines: list[str] = []
    try:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if "realtime started" in line:
                marks.setdefault("plant_start_wall", time.monotonic())
            up = re.search(r"up: rate_loop \(pid (\d+)\)", line)
            if up and "starver" not in marks:
                pid = int(up.group(1))
                marks["starver"] = threading.Thread(target=_starve, args=(pid, marks), daemon=True)
                marks["starver"].start()
        code = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "\n".join(lines)
    assert code == EXIT_FLIGHT_FAILED, text[-3000:]
    assert re.search(r"\[omni\] rate loop DEGRADED from t = [0-9.]+ s", text), text[-3000:]
    assert "SAFE HOLD: DEGRADED" in text, text[-3000:]
    assert "flight failed (exit code 3)" in text
