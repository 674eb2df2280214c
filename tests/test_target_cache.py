"""The target values kept between target copies (training/target_cache.py); the replay's state
keys they rest on are tested in tests/test_replay.py."""

from __future__ import annotations

import numpy as np
import torch

from controller.learning.replay import FrameReplay
from tests.test_replay import grow_randomly
from training.dqn import QNetwork, best_next_values
from training.target_cache import TargetCache


def test_the_cache_gives_the_target_networks_values_and_computes_each_state_once():
    torch.manual_seed(3)
    target = QNetwork(3 * 4, (16,))
    replay, rng = FrameReplay(50, 3, 4), np.random.default_rng(1)
    grow_randomly(replay, rng, 80)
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
        grow_randomly(replay, rng, 9)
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
