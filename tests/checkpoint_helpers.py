"""Checkpoint contents that say which save they came from, for the store's and the crash tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.checkpoint.store import CheckpointStore
from controller.learning.replay import FrameReplay

MODEL = "mmqn-test-0001"


def make_groups(k: int) -> dict[str, dict[str, np.ndarray]]:
    """Content that says which save it came from: every array is derived from k."""
    replay = FrameReplay(16, 3, columns=4)
    replay.start_episode(np.full(4, k, dtype=np.float32))
    for step in range(5):
        replay.add(step % 3, float(k) / 10, np.full(4, k + step, dtype=np.float32), terminated=step == 4)
    weights = {
        "online.fc0.weight": np.full((6, 4), k, dtype=np.float32),
        "online.fc0.bias": np.arange(6, dtype=np.float64) + k,
        "steps": np.array(k, dtype=np.int64),
        "mask": np.array([True, False, k % 2 == 0]),
        "codes": np.array([k, 2, 3], dtype=np.uint16),
    }
    return {"weights": weights, "replay": replay.get_state()}


def make_meta(k: int) -> dict:
    return {"k": k, "epsilon_step": 10 * k, "epsilon": 0.25, "mode": "EXPLORING", "learning": True,
            "rng": np.random.default_rng(k).bit_generator.state, "note": None, "history": [1.5, -2]}


def new_store(directory: Path, **kwargs) -> CheckpointStore:
    return CheckpointStore(directory, kwargs.pop("model_id", MODEL), kwargs.pop("memory_frames", 5), **kwargs)


def save_k(store: CheckpointStore, k: int) -> Path:
    return store.save(make_groups(k), make_meta(k))


def assert_content(loaded, k: int) -> None:
    expected = make_groups(k)
    assert loaded.groups.keys() == expected.keys()
    for group, arrays in expected.items():
        assert loaded.groups[group].keys() == arrays.keys()
        for key, value in arrays.items():
            got = loaded.groups[group][key]
            assert got.dtype == value.dtype and got.shape == value.shape, (group, key)
            np.testing.assert_array_equal(got, value)
    assert loaded.meta == make_meta(k)


def checkpoint_dirs(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("ckpt-"))


def truncate(path: Path) -> None:
    data = (path / "weights.npz").read_bytes()
    (path / "weights.npz").write_bytes(data[: len(data) // 2])
