"""Drive an :class:`~omni_mavlink.bridge.OffboardBridge` over a real :class:`~omni_mavlink.link.Link`.

Used by the ``mavlink_bridge`` node (from a timer) and by tests without ROS.  ``poll(now)`` reads
everything pending, feeds the bridge, sends what is due.  :func:`connect` opens the link and waits for
the flight computer's HEARTBEAT, raising :class:`~omni_mavlink.link.LinkError` with a message that
names the URL and what went wrong (connection refused = nothing listening; silence = wrong port, host
unreachable, signing key mismatch or wrong system id).
"""

from __future__ import annotations

import time
from typing import Any

from omni_mavlink import dialect
from omni_mavlink.bridge import BridgeParams, OffboardBridge
from omni_mavlink.link import Link, LinkError


class BridgeIO:
    def __init__(self, url: str, params: BridgeParams, signing_key: bytes | None = None,
                 clock=time.monotonic) -> None:
        self.clock = clock
        self.link = Link(url, params.system_id, params.component_id, signing_key=signing_key)
        self.bridge = OffboardBridge(params, dialect.load(), start_time_s=clock())

    def poll(self, now: float | None = None) -> float:
        now = self.clock() if now is None else now
        for msg in self.link.receive():
            self.bridge.handle(msg, now)
        for msg in self.bridge.tick(now):
            self.link.send(msg)
        return now

    def run_for(self, seconds: float, period_s: float = 0.005, each=None) -> None:
        """Poll for ``seconds`` (tests, tools); ``each(now)`` is called before every poll."""
        end = self.clock() + seconds
        while True:
            now = self.clock()
            if now >= end:
                return
            if each is not None:
                each(now)
            self.poll(now)
            self.link.wait(min(period_s, max(0.0, end - now)))

    def wait_connected(self, timeout_s: float, each=None) -> None:
        """Poll until the FC HEARTBEAT arrives; LinkError naming the URL and the cause otherwise."""
        end = self.clock() + timeout_s
        while self.clock() < end:
            now = self.clock()
            if each is not None:
                each(now)
            self.poll(now)
            if self.bridge.fc.connected:
                return
            self.link.wait(0.01)
        p = self.bridge.params
        cause = self.link.last_error or ("no reply: wrong port or host, host unreachable, a signing key "
                                         "mismatch, or a different flight computer system id")
        rejected = self.link.frames_rejected_signature
        if rejected:
            cause = f"{rejected} frames rejected for their signature: signing key mismatch or peer not signing"
        raise LinkError(f"no HEARTBEAT from flight computer {p.target_system}/{p.target_component} at "
                        f"{self.link.url} within {timeout_s:g} s ({cause})")

    def close(self) -> None:
        self.link.close()


def connect(url: str, params: BridgeParams, signing_key: bytes | None = None, timeout_s: float = 3.0) -> BridgeIO:
    io = BridgeIO(url, params, signing_key)
    try:
        io.wait_connected(timeout_s)
    except Exception:
        io.close()
        raise
    return io
