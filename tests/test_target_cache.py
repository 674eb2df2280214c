"""The target values kept between target copies (training/target_cache.py) and the replay's state
keys they rest on."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from controller.learning.replay import FrameReplay
from training.dqn import QNetwork, best_next_values
from training.target_cache import TargetCache

COLUMNS = 4


def _grow(replay: FrameReplay, rng: np.random.Generator, steps: int) -> None:
    """Random frames in episodes of 1-9 steps (so stacks are cut at episode starts)."""
    for _ in range(steps):
        if replay._episode_first < 0 or rng.random() < 0.15:
            replay.start_episode(rng.random(COLUMNS, dtype=np.float32))
        else:
            replay.add(int(rng.integers(3)), float(rng.random()), rng.random(COLUMNS, dtype=np.float32),
                       terminated=bool(rng.random() < 0.05))


@pytest.mark.parametrize("n_step", [1, 3])
def test_equal_keys_are_equal_states_while_the_ring_turns(n_step):
    replay, rng = FrameReplay(40, 3, COLUMNS), np.random.default_rng(0)
    _grow(replay, rng, 60)
    seen: dict[tuple[int, int], np.ndarray] = {}
    cut = 0
    for _ in range(30):   # the ring turns over several times: slots rewritten, stacks cut by the oldest frame
        batch, keys = replay.sample_keyed(64, rng, n_step, 0.9)
        np.testing.assert_array_equal(batch.next_states, replay._states(keys.newest))
        for i, first, state in zip(keys.newest, keys.first, batch.next_states, strict=True):
            key = (int(i), int(first))
            if key in seen:
                np.testing.assert_array_equal(seen[key], state)
            seen[key] = state
            cut += first > i - 2 and first == max(0, replay.next_index - replay.capacity)
        _grow(replay, rng, 7)
    assert cut > 0, "the test must see stacks cut by the replay's oldest frame"
    assert len({i for i, _ in seen}) < len(seen), "the test must see one frame under two keys"


def test_the_cache_gives_the_target_networks_values_and_computes_each_state_once():
    torch.manual_seed(3)
    target = QNetwork(3 * COLUMNS, (16,))
    replay, rng = FrameReplay(50, 3, COLUMNS), np.random.default_rng(1)
    _grow(replay, rng, 80)
    cache = TargetCache(replay.capacity)
    for round_ in range(12):
        batch, keys = replay.sample_keyed(96, rng)
        before = cache.computed
        best = cache.best_next(target, batch.next_states, keys)
        np.testing.assert_allclose(best.numpy(), best_next_values(target, batch.next_states).numpy(),
                                   rtol=1e-6, atol=1e-7)
        assert cache.computed - before <= len(np.unique(keys.newest))
        if round_ == 6:
            again = cache.computed
            cache.best_next(target, batch.next_states, keys)
            assert cache.computed == again, "a state valued since the last clear() is read back"
            cache.clear()
            cache.best_next(target, batch.next_states, keys)
            assert cache.computed == again + len(np.unique(keys.newest)), "clear() forgets every value"
        _grow(replay, rng, 9)
    assert cache.read > cache.computed   # 96 draws a round from at most 49 transitions


def test_a_trainers_target_copy_and_load_clear_its_cache(tmp_path):
    from training.config import TrainConfig
    from training.train import Trainer

    trainer = Trainer(TrainConfig(total_steps=10, hidden=(8,), replay_size=64, batch_size=4, learning_starts=4,
                                  loop="sync"), tmp_path)
    cache = trainer.target_cache
    cache._index[:] = 7
    trainer.sync_target()
    assert (cache._index == -1).all()
    trainer.save()
    cache._index[:] = 7
    trainer.load()
    assert (cache._index == -1).all()
