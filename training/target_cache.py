"""The target network's values of replay states, kept until the target network changes.

A DQN target needs max_a' Q_target(s', a') for every sampled next state s'. The target network
is a copy that changes once in target_update_every steps (1,000), while the learner draws 32
transitions an update from a replay of 10,000: each state is drawn about 3 times between two
copies, and the target pass was about 13% of an update (docs/training.md, Throughput). The pipelined
loop (training/actor.py) draws a chunk's batches at once; `TargetCache` computes the value of
each next state of the chunk it has not already computed since the last copy, in one pass, and
reads the others back.

A state is known by its StateKeys (controller/learning/replay.py): its newest frame's global
index and the oldest frame its stack reads. Equal keys are equal states, because the replay
never rewrites a frame it can still sample, so a value read back is the value the target
network gives that state now; the cache holds one value per replay slot, and a slot's next
owner (a newer frame, or the same frame with its stack cut by the replay's oldest frame) has
another key. Only the rows that go into one pass differ from computing every state afresh,
which can move a value in its last bit (a matrix product's blocking depends on the rows);
the same seed still gives the same weights (tests/test_training_loops.py).

`clear()` on every target copy and whenever the target's weights are loaded; double DQN values
next states with the online network, which changes every update, so it is not cached.
"""

from __future__ import annotations

import numpy as np
import torch

from controller.learning.replay import StateKeys
from training.dqn import QNetwork, best_next_values


class TargetCache:
    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._value = np.zeros(capacity, dtype=np.float32)
        self._index = np.full(capacity, -1, dtype=np.int64)   # -1: nothing kept (global indices are >= 0)
        self._first = np.full(capacity, -1, dtype=np.int64)
        self.computed = 0   # states valued by the target network since the cache was made
        self.read = 0       # and values read back instead

    def clear(self) -> None:
        """The target network changed: forget every value."""
        self._index.fill(-1)

    def best_next(self, target: QNetwork, next_states: np.ndarray, keys: StateKeys,
                  device: torch.device | None = None) -> torch.Tensor:
        """max_a' target(s', a') for each row of `next_states` (whose keys are `keys`), on `device`:
        one pass of `target` over the rows whose key has no value kept, each key once."""
        slots = keys.newest % self.capacity
        missing = np.flatnonzero((self._index[slots] != keys.newest) | (self._first[slots] != keys.first))
        computed = 0
        if missing.size:
            _, first_row = np.unique(keys.newest[missing], return_index=True)
            rows = missing[first_row]
            values = best_next_values(target, next_states[rows], device).cpu().numpy()
            kept = slots[rows]
            self._value[kept], self._index[kept], self._first[kept] = values, keys.newest[rows], keys.first[rows]
            computed = len(rows)
        self.computed += computed
        self.read += len(slots) - computed
        best = torch.from_numpy(self._value[slots])
        return best if device is None else best.to(device)
