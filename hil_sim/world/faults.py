"""Fault injection for one sensor stream: dropout, frozen frames, NaN frames, latency.

A real driver misbehaves in these ways; the controller must survive each. The
injector sits between the simulated sensor and whoever consumes it (env or HIL node).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from hil_sim.world.config import SensorFaults

T = TypeVar("T")


@dataclass(frozen=True)
class Delivery(Generic[T]):
    """A reading as delivered: its content and the time it was measured."""

    stamp: float
    value: T


class FaultInjector(Generic[T]):
    """Turns the true reading stream into the delivered one, seeded and replayable."""

    def __init__(self, faults: SensorFaults, rng: np.random.Generator, nan_like) -> None:
        self._faults = faults
        self._rng = rng
        self._nan_like = nan_like  # value -> a NaN reading of the same shape
        self._queue: deque[Delivery[T]] = deque()
        self._last: Delivery[T] | None = None
        self._frozen_left = 0

    def push(self, now: float, value: T) -> Delivery[T] | None:
        """Feed the reading measured at `now`; return what arrives at `now`, or None."""
        f = self._faults
        if not f.active:
            return Delivery(now, value)
        self._queue.append(Delivery(now, value))
        arrived: Delivery[T] | None = None
        while self._queue and self._queue[0].stamp <= now - f.latency_s + 1e-12:
            arrived = self._queue.popleft()
        if arrived is None:
            return None
        # One draw per fault kind and reading, in a fixed order, so runs replay exactly.
        draws = self._rng.random(3)
        if self._frozen_left > 0 and self._last is not None:
            self._frozen_left -= 1
            return Delivery(now, self._last.value)
        if draws[0] < f.frozen and self._last is not None:
            self._frozen_left = f.frozen_steps - 1
            return Delivery(now, self._last.value)
        if draws[1] < f.dropout:
            return None
        if draws[2] < f.nan_frame:
            arrived = Delivery(arrived.stamp, self._nan_like(arrived.value))
        self._last = arrived
        return arrived


def nan_array(value: np.ndarray) -> np.ndarray:
    return np.full_like(value, np.nan)
