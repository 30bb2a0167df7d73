"""A pure model of a radio link: latency, jitter, loss and a baud-rate limit, in explicit time.

Used by the ``link_emulator`` process (wall clock, between sockets / pseudo-terminals) and by the
ROS-free link flight (:mod:`omni_harness.sim_link`, simulated time), so both see the same link.

* Serialisation: a frame of n bytes occupies the channel for ``n * 10 / baud`` s (8N1: 10 bits per
  byte); frames queue behind each other (a radio's buffer).  ``baud = 0``: no limit.
* Buffer: a frame that would wait longer than ``max_queue_s`` in the queue is dropped (overflow).
* Loss: each frame is dropped with probability ``loss`` (independent, seeded).
* Latency: ``latency_s`` plus uniform jitter in [0, ``jitter_s``] after serialisation; delivery keeps
  the order of sending (a serial radio does not reorder).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from omni_model.params import spec, validate


@dataclass(frozen=True)
class LinkModelParams:
    latency_s: float = spec("one-way latency after serialisation", "s", 0.0, 10.0, default=0.0)
    jitter_s: float = spec("uniform extra latency in [0, jitter_s]", "s", 0.0, 10.0, default=0.0)
    loss: float = spec("probability that a frame is lost", "", 0.0, 1.0, default=0.0)
    baud: float = spec("channel rate, bit/s (10 bits per byte); 0 = unlimited", "bit/s", 0.0, 1e9, default=0.0)
    max_queue_s: float = spec("frames that would queue longer than this are dropped", "s", 0.0, 60.0,
                              exclusive_minimum=True, default=1.0)
    seed: int = spec("random seed of loss and jitter", "", 0, 2**31 - 1, default=0)

    def __post_init__(self) -> None:
        validate(self, "link.")


class LinkModel:
    """One direction of a link."""

    def __init__(self, params: LinkModelParams | None = None) -> None:
        self.params = params or LinkModelParams()
        self._rng = np.random.default_rng(self.params.seed)
        self._busy_until = -math.inf
        self._last_arrival = -math.inf
        self._queue: deque[tuple[float, bytes]] = deque()
        self.frames_in = 0
        self.frames_lost = 0
        self.frames_overflow = 0
        self.frames_out = 0
        self.bytes_in = 0

    def push(self, t: float, data: bytes) -> bool:
        """Offer a frame at time ``t``; False if it was lost or overflowed."""
        p = self.params
        self.frames_in += 1
        self.bytes_in += len(data)
        start = max(float(t), self._busy_until)
        if start - t > p.max_queue_s:
            self.frames_overflow += 1
            return False
        done = start + (len(data) * 10.0 / p.baud if p.baud > 0 else 0.0)
        self._busy_until = done
        if p.loss > 0.0 and self._rng.random() < p.loss:
            self.frames_lost += 1
            return False
        jitter = self._rng.uniform(0.0, p.jitter_s) if p.jitter_s > 0 else 0.0
        arrival = max(done + p.latency_s + jitter, self._last_arrival)
        self._last_arrival = arrival
        self._queue.append((arrival, bytes(data)))
        return True

    def pop(self, t: float) -> list[bytes]:
        """Frames delivered by time ``t``, in order."""
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(self._queue.popleft()[1])
        self.frames_out += len(out)
        return out

    def next_arrival(self) -> float:
        return self._queue[0][0] if self._queue else math.inf

    def __len__(self) -> int:
        return len(self._queue)
