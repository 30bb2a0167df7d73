"""``link_emulator``: relay bytes between two link endpoints with the latency, loss and baud rate of a radio.

    link_emulator --a udpin:127.0.0.1:14550 --b udpout:127.0.0.1:14540 --latency 0.029 --loss 0.01 --baud 57600

Side A faces the bridge, side B the flight computer; each direction has its own
:class:`omni_mavlink.link_model.LinkModel` (same parameters, different seeds).  Either side may be a
serial device (``serial:/dev/pts/N[:BAUD]``, e.g. one end of a ``socat`` pty pair), so a serial radio
is emulated end to end: bridge <-> pty pair <-> emulator <-> pty pair <-> endpoint.  Bytes are relayed
as read (datagrams stay whole); nothing is parsed, so malformed frames pass through like on a radio.

Stdout: a JSON line every 5 s with the counters of both directions.
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import sys
import time

from omni_mavlink.link import Link, LinkError
from omni_mavlink.link_model import LinkModel, LinkModelParams


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--a", required=True, help="bridge-side URL (e.g. udpin:127.0.0.1:14550)")
    parser.add_argument("--b", required=True, help="flight-computer-side URL (e.g. udpout:127.0.0.1:14540)")
    parser.add_argument("--latency", type=float, default=0.0, help="one-way latency, s")
    parser.add_argument("--jitter", type=float, default=0.0, help="uniform extra latency, s")
    parser.add_argument("--loss", type=float, default=0.0, help="frame loss probability")
    parser.add_argument("--baud", type=float, default=0.0, help="bit/s, 0 = unlimited")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=0.0, help="s, 0 = run until killed")


def run(args: argparse.Namespace) -> int:
    try:
        params = LinkModelParams(latency_s=args.latency, jitter_s=args.jitter, loss=args.loss, baud=args.baud,
                                 seed=args.seed)
        a = Link(args.a, 254, 0)
        b = Link(args.b, 254, 0)
    except (LinkError, ValueError) as error:
        print(f"link_emulator: error: {error}", file=sys.stderr)
        return 2
    import dataclasses

    a_to_b = LinkModel(params)
    b_to_a = LinkModel(dataclasses.replace(params, seed=params.seed + 1))
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("now", True))
    t0 = time.monotonic()
    next_report = t0 + REPORT_S
    windows = _Windows(a_to_b, b_to_a, t0)
    print(json.dumps({"event": f"relaying {a.url} <-> {b.url}", "a_port": a.local_port, "b_port": b.local_port}),
          flush=True)
    try:
        while not stop["now"]:
            now = time.monotonic()
            if args.duration and now - t0 > args.duration:
                break
            wake = min(a_to_b.next_arrival(), b_to_a.next_arrival(), now + 0.05)
            try:
                select.select([a.fileno(), b.fileno()], [], [], max(0.0, wake - now))
            except (OSError, ValueError):
                time.sleep(0.001)
            now = time.monotonic()
            for chunk in a.read_bytes():
                a_to_b.push(now, chunk)
            for chunk in b.read_bytes():
                b_to_a.push(now, chunk)
            for chunk in a_to_b.pop(now):
                b.send_bytes(chunk)
            for chunk in b_to_a.pop(now):
                a.send_bytes(chunk)
            if now >= next_report:
                next_report = now + REPORT_S
                windows.report(now)
    finally:
        windows.report(time.monotonic(), final=True)
        a.close()
        b.close()
    return 0


REPORT_S = 2.0  # status line period; bytes_per_s is measured over each such window


class _Windows:
    """Status lines: counters per direction and the bytes/s of the last window (and the peak so far)."""

    def __init__(self, a_to_b: LinkModel, b_to_a: LinkModel, t0: float) -> None:
        self.models = {"a_to_b": a_to_b, "b_to_a": b_to_a}
        self.last = {k: (t0, 0) for k in self.models}
        self.peak = {k: 0.0 for k in self.models}
        self.t0 = t0

    def report(self, now: float, final: bool = False) -> None:
        line: dict = {}
        for key, m in self.models.items():
            t_prev, b_prev = self.last[key]
            rate = (m.bytes_in - b_prev) / (now - t_prev) if now - t_prev >= 0.5 * REPORT_S else None
            if rate is not None:
                self.peak[key] = max(self.peak[key], rate)
                self.last[key] = (now, m.bytes_in)
            line[key] = dict(_counters(m), bytes_per_s=None if rate is None else round(rate, 1),
                             peak_bytes_per_s=round(self.peak[key], 1),
                             mean_bytes_per_s=round(m.bytes_in / max(1e-9, now - self.t0), 1))
        if final:
            line["final"] = True
        print(json.dumps(line), flush=True)


def _counters(m: LinkModel) -> dict:
    return {"in": m.frames_in, "out": m.frames_out, "lost": m.frames_lost, "overflow": m.frames_overflow,
            "bytes": m.bytes_in}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="link_emulator", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
