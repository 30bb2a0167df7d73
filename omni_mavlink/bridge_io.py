"""Drive an :class:`~omni_mavlink.bridge.OffboardBridge` over a real :class:`~omni_mavlink.link.Link`.

Used by the ``mavlink_bridge`` node (from a timer) and by tests without ROS.  ``poll(now)`` reads
everything pending, feeds the bridge, sends what is due.  :func:`connect` opens the link and waits for
the flight computer's HEARTBEAT, raising :class:`~omni_mavlink.link.LinkError` with a message that
names the URL and what went wrong (connection refused = nothing listening; silence = wrong port, host
unreachable, signing key mismatch or wrong system id).
"""

from __future__ import annotations

import time

from omni_mavlink import dialect
from omni_mavlink.bridge import BridgeParams, OffboardBridge
from omni_mavlink.link import Link, LinkError


class BridgeIO:
    """``bandwidth_Bps``: the capacity of a UDP radio (a serial link's is its baud rate / 10); 0 = unlimited.

    ``lock_address``: on udpin, once the FC's HEARTBEAT is taken, frames from any other address are
    dropped (counted ``foreign_address``) until the link is lost.
    """

    def __init__(self, url: str, params: BridgeParams, signing_key: bytes | None = None,
                 clock=time.monotonic, bandwidth_Bps: float = 0.0, lock_address: bool = True) -> None:
        self.clock = clock
        self.link = Link(url, params.system_id, params.component_id, signing_key=signing_key)
        capacity = self.link.capacity_Bps or float(bandwidth_Bps)
        try:
            self.bridge = OffboardBridge(params, dialect.load(), start_time_s=clock(), capacity_Bps=capacity,
                                         signed=signing_key is not None)
        except Exception:
            self.link.close()
            raise
        self.lock_address = lock_address

    def poll(self, now: float | None = None) -> float:
        now = self.clock() if now is None else now
        bridge = self.bridge
        for msg in self.link.receive():
            was_connected = bridge.fc.connected
            taken = bridge.handle(msg, now)
            if taken and self.lock_address and not was_connected and bridge.fc.connected and \
                    msg.get_type() == "HEARTBEAT" and self.link.locked_peer is None:
                self.link.lock_peer(getattr(msg, "_omni_source", None))
        if not bridge.fc.connected and self.link.locked_peer is not None:
            self.link.lock_peer(None)  # link lost: a restarted FC may come from a new port
        for msg in bridge.tick(now):
            self.link.send(msg)
        if not bridge.fc.connected and self.link.locked_peer is not None:
            self.link.lock_peer(None)
        return now

    def rejected(self) -> dict[str, int]:
        """Every frame dropped, by reason: the link's (framing, signature, address) and the bridge's."""
        out = dict(self.link.rejected_by_reason())
        for reason, n in self.bridge.rejected.items():
            out[reason] = out.get(reason, 0) + n
        return out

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
        fc_ids = f"{p.target_system or '?'}/{p.target_component or '?'}"
        cause = self.link.last_error or ("no reply: wrong port or host, host unreachable, a signing key "
                                         "mismatch, or a different flight computer system id")
        rejected = self.link.frames_rejected_signature
        if rejected:
            cause = f"{rejected} frames rejected for their signature: signing key mismatch or peer not signing"
        raise LinkError(f"no HEARTBEAT from flight computer {fc_ids} at "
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
