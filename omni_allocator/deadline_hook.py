"""The rate_loop node's deadline monitor, OS scheduling and safe hold when DEGRADED (realtime mode).

Kept apart from omni_allocator.node so the node gains only a few calls:

* ``DeadlineHook(node, nominal_rate_hz)`` in the constructor (before the unknown-parameter check):
  declares ``deadline.*`` (omni_ros.deadline.DeadlineParams) and ``realtime.*``
  (RealtimeParams) and the ``/diagnostics`` publisher;
* ``hook.after_start_up()`` once the process is up: SCHED_FIFO / CPU affinity for the process's
  threads (where the OS permits; a one-line note either way);
* ``hook.tick(now_s)`` after each realtime tick that started on time (wall time);
  ``hook.command(age_s)`` for each offboard command (cmd/thrust) with its age at arrival;
  ``hook.check()`` from the 10 Hz status timer, which also runs while the loop thread is held up;
* ``hook.hold`` -- True while the loop must hold its safe command instead of the offboard ones;
* ``hook.fill(msg)`` fills the DEGRADED fields of a RateLoopStatus.

On a DEGRADED transition it publishes ``rate_loop/status`` and ``/diagnostics`` (ERROR) at
once and logs one line; ``/diagnostics`` is published at 1 Hz otherwise (OK / ERROR).
"""

from __future__ import annotations

import threading
import time

from omni_ros.deadline import DeadlineMonitor, DeadlineParams, RealtimeParams, apply_realtime
from omni_ros import topics

DIAGNOSTICS_PERIOD_S = 1.0
# SCHED_FIFO priority of the rate loop by default (realtime mode): above the plant's (omni_sim.node), whose
# integration catches up after a late wake-up while a late tick of this loop is simply late.
RATE_LOOP_PRIORITY = 60


class DeadlineHook:
    def __init__(self, node, nominal_rate_hz: float, enabled: bool) -> None:
        self.node = node
        self.enabled = enabled  # realtime only: in lockstep the loop's rate is the plant's, by construction
        params = node.parameters.declare("deadline", DeadlineParams, "deadline.", on_change=self._on_params)
        self.realtime = node.parameters.declare("realtime", RealtimeParams, "realtime.", read_only=True,
                                                defaults={"priority": RATE_LOOP_PRIORITY})
        self.monitor = DeadlineMonitor(nominal_rate_hz, params)
        # The offboard commands that arrive on time (max_command_age_s), against their 50 Hz.
        self.commands = DeadlineMonitor(topics.OFFBOARD_RATE_HZ, params)
        self.hold = False
        self.on_transition = None  # callable(): publish the status at once
        self._last_diag = 0.0
        self._reported = False
        self._lock = threading.RLock()  # tick() from the loop thread, check() from the executor's; re-entered by on_transition
        self.pub_diag = None
        if enabled:
            from diagnostic_msgs.msg import DiagnosticArray

            self.pub_diag = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS_TOPIC, 10)

    def _on_params(self, params: DeadlineParams) -> None:
        self.monitor.set_params(params)
        self.commands.set_params(params)

    def after_start_up(self) -> None:
        if not self.enabled:
            return
        note = apply_realtime(self.realtime, "rate_loop")
        if note:
            self.node.get_logger().info(note)

    def tick(self, now_s: float) -> None:
        if self.enabled:
            with self._lock:
                self.monitor.tick(now_s)
                self._update(now_s)

    def command(self, age_s: float, onboard_s: float) -> None:
        """An offboard command arrived ``age_s`` after the state it answers, at onboard time ``onboard_s``.

        The command watch runs on the onboard clock (the gyro samples' stamps; in the sim's realtime
        mode the wall clock, as the plant never slows down): when the vehicle's clock stops (the end
        of a simulated flight) the offboard nodes stop too, and that is not a late controller.
        """
        if self.enabled:
            with self._lock:
                if age_s <= self.monitor.params.max_command_age_s:
                    self.commands.tick(onboard_s)
                else:
                    self.commands.check(onboard_s)
                    if self.commands._start is None:
                        self.commands._start = onboard_s  # late from the first one: the window starts here
                self._update(time.perf_counter())

    @property
    def degraded(self) -> bool:
        return self.monitor.degraded or self.commands.degraded

    def check(self) -> None:
        if self.enabled:
            with self._lock:
                now = time.perf_counter()
                self.monitor.check(now)
                onboard_ns = getattr(self.node, "_latest_imu_ns", None)
                if onboard_ns is not None:
                    self.commands.check(onboard_ns * 1e-9)
                self._update(now)

    def _update(self, now_s: float) -> None:
        m = self.monitor
        degraded = self.degraded
        # Hold only when the loop itself cannot keep its rate: late offboard commands are reported
        # (DEGRADED) but still flown -- the freshest command beats zero body rate, and commands that
        # stop altogether are held by their own staleness watchdog (command_timeout_s).
        self.hold = self.monitor.degraded and m.params.safe_hold_when_degraded
        if degraded != self._reported:
            self._reported = degraded
            if degraded:
                what = " -- SAFE HOLD (last thrust, zero body rate)" if self.hold else ""
                self.node.get_logger().error(f"{self.reason}{what}")
            else:
                self.node.get_logger().warning(f"DEGRADED cleared: loop {m.rate_hz:.0f} Hz, on-time commands "
                                               f"{self.commands.rate_hz:.0f} Hz for {m.params.recover_s:g} s")
            self._publish_diagnostics(now_s)
            if self.on_transition is not None:
                self.on_transition()
        elif now_s - self._last_diag >= DIAGNOSTICS_PERIOD_S:
            self._publish_diagnostics(now_s)

    @property
    def reason(self) -> str:
        if self.monitor.degraded:
            return self.monitor.describe("rate loop ")
        if self.commands.degraded:
            return self.commands.describe(f"offboard commands on time (<= {self.monitor.params.max_command_age_s * 1e3:.0f} ms) ")
        return ""

    def fill(self, msg) -> None:
        m = self.monitor
        now = time.perf_counter()
        msg.degraded = bool(self.enabled and self.degraded)
        msg.rate_hz = float(m.rate_hz if self.enabled else m.nominal_rate_hz)
        onboard_ns = getattr(self.node, "_latest_imu_ns", None)
        commands_s = self.commands.degraded_s(onboard_ns * 1e-9) if onboard_ns is not None else 0.0
        msg.degraded_s = float(max(m.degraded_s(now), commands_s) if self.enabled else 0.0)
        if self.hold:
            # DEGRADED adds to the reason: a stale input the loop already holds for keeps its name.
            msg.reason = f"{msg.reason}; {self.reason}" if msg.safe_hold and msg.reason else self.reason
            msg.safe_hold = True

    def _publish_diagnostics(self, now_s: float) -> None:
        if self.pub_diag is None:
            return
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        self._last_diag = now_s
        m = self.monitor
        status = DiagnosticStatus()
        status.name = f"{self.node.get_fully_qualified_name()}: rate loop deadline"
        status.hardware_id = self.node.get_namespace()
        status.level = DiagnosticStatus.ERROR if self.degraded else DiagnosticStatus.OK
        status.message = self.reason or f"{m.rate_hz:.0f} Hz"
        status.values = [KeyValue(key=k, value=v) for k, v in (
            ("rate_hz", f"{m.rate_hz:.1f}"), ("nominal_rate_hz", f"{m.nominal_rate_hz:g}"),
            ("commands_on_time_hz", f"{self.commands.rate_hz:.1f}"),
            ("min_rate_fraction", f"{m.params.min_rate_fraction:g}"), ("window_s", f"{m.params.window_s:g}"),
            ("degraded_s", f"{m.degraded_s(now_s):.3f}"), ("safe_hold", str(self.hold).lower()))]
        array = DiagnosticArray()
        array.header.stamp = self.node.get_clock().now().to_msg()
        array.status = [status]
        try:
            self.pub_diag.publish(array)
        except Exception:  # noqa: BLE001 -- shutting down
            pass
