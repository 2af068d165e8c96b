"""The tele-operation channel: messages cross it with a one-way latency plus jitter.

Tele-operation literature reports 100-300 ms one-way as typical; the default is 150 ms with
20 ms jitter. Jitter is drawn per message (uniform in [-jitter, +jitter], never making a
delay negative), and the channel keeps order (a message never overtakes an earlier one), as
a TCP-like transport does.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class LatencyChannel:
    latency_ms: float = 150.0
    jitter_ms: float = 20.0
    seed: int = 0
    _queue: deque = field(default_factory=deque, init=False, repr=False)
    _last_arrival_s: float = field(default=-np.inf, init=False, repr=False)

    def __post_init__(self):
        if self.latency_ms < 0 or self.jitter_ms < 0:
            raise ValueError("latency and jitter must be >= 0 ms")
        self._rng = np.random.default_rng(self.seed)

    def delay_s(self) -> float:
        jitter = self._rng.uniform(-self.jitter_ms, self.jitter_ms) if self.jitter_ms > 0 else 0.0
        return max(self.latency_ms + jitter, 0.0) / 1000.0

    def send(self, t_sent_s: float, message: Any) -> float:
        """Queue a message sent at ``t_sent_s``; returns its arrival time."""
        arrival = max(t_sent_s + self.delay_s(), self._last_arrival_s)
        self._last_arrival_s = arrival
        self._queue.append((arrival, message))
        return arrival

    def receive(self, t_now_s: float) -> list[tuple[float, Any]]:
        """All messages that have arrived by ``t_now_s``, oldest first, as (arrival_s, message)."""
        out = []
        while self._queue and self._queue[0][0] <= t_now_s + 1e-12:
            out.append(self._queue.popleft())
        return out

    def pending(self) -> int:
        return len(self._queue)
