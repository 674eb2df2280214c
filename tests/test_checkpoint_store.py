"""The robot's checkpoint store (docs/design.md §7): round trip, keep 3, the latest pointer, and
failed saves that leave what was saved before intact. Damage and pickles:
tests/test_checkpoint_damage.py."""

from __future__ import annotations

import json
import logging
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from bench.checkpoint_measure import measure_checkpoint
from controller.checkpoint.format import sha256_hex
from controller.checkpoint.store import CheckpointStore
from controller.learning.replay import FrameReplay
from tests.checkpoint_helpers import (
    MODEL,
    assert_content,
    checkpoint_dirs,
    new_store,
    save_k,
    truncate,
)

# -- round trip, keep, pointer ---------------------------------------------------------------

def test_round_trip_keeps_arrays_dtypes_and_meta(store: CheckpointStore, directory: Path) -> None:
    path = save_k(store, 7)
    assert path == directory / "ckpt-00000001"
    assert sorted(p.name for p in path.iterdir()) == ["manifest.json", "meta.json", "replay.npz", "weights.npz"]
    loaded = store.load_latest()
    assert loaded is not None and loaded.path == path and loaded.sequence == 1 and loaded.skipped == ()
    assert_content(loaded, 7)
    assert loaded.created.endswith("+00:00")
    manifest = json.loads((path / "manifest.json").read_text())
    assert (manifest["format_version"], manifest["model_id"], manifest["memory_frames"]) == (1, MODEL, 5)
    assert manifest["files"]["weights.npz"] == {"size": (path / "weights.npz").stat().st_size,
                                                "sha256": sha256_hex((path / "weights.npz").read_bytes())}


def test_loaded_state_resumes_replay_and_rng(store: CheckpointStore) -> None:
    replay = FrameReplay(16, 3, columns=4)
    rng = np.random.default_rng(3)
    replay.start_episode(rng.random(4, dtype=np.float32))
    for _ in range(9):
        replay.add(int(rng.integers(3)), float(rng.normal()), rng.random(4, dtype=np.float32), False)
    store.save({"replay": replay.get_state()}, {"rng": rng.bit_generator.state})
    loaded = store.load_latest()
    resumed_replay = FrameReplay(16, 3, columns=4)
    resumed_replay.set_state(loaded.groups["replay"])
    resumed_rng = np.random.default_rng()
    resumed_rng.bit_generator.state = loaded.meta["rng"]
    a, b = replay.sample(8, rng), resumed_replay.sample(8, resumed_rng)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert rng.random() == resumed_rng.random()


def test_keeps_the_newest_three_and_moves_latest(store: CheckpointStore, directory: Path) -> None:
    for k in range(1, 6):
        save_k(store, k)
        assert (directory / "latest").read_text() == f"ckpt-{k:08d}\n"
    assert checkpoint_dirs(directory) == ["ckpt-00000003", "ckpt-00000004", "ckpt-00000005"]
    assert not [p for p in directory.iterdir() if p.name.startswith(".tmp-") or p.name == "latest.tmp"]
    loaded = store.load_latest()
    assert loaded.sequence == 5
    assert_content(loaded, 5)


def test_keep_is_configurable(directory: Path) -> None:
    store = new_store(directory, keep=1)
    for k in range(3):
        save_k(store, k)
    assert checkpoint_dirs(directory) == ["ckpt-00000003"]


def test_latest_decides_even_over_a_newer_directory(store: CheckpointStore, directory: Path) -> None:
    # a crash between the rename and the pointer's move leaves ckpt-3 unannounced: latest wins
    for k in (1, 2, 3):
        save_k(store, k)
    (directory / "latest").write_text("ckpt-00000002\n")
    loaded = store.load_latest()
    assert loaded.sequence == 2 and loaded.skipped == ()
    assert_content(loaded, 2)


@pytest.mark.parametrize(("pointer", "reason"), [
    (None, "latest is missing; choosing by sequence number"),
    ("../../etc/passwd\n", "latest names '../../etc/passwd', which is not a checkpoint name"),
    ("ckpt-00000009\n", "latest names ckpt-00000009, which does not exist"),
    ("ckpt-3\n", "latest names 'ckpt-3', which is not a checkpoint name"),
])
def test_a_bad_latest_pointer_falls_back_to_the_newest(store: CheckpointStore, directory: Path,
                                                        caplog: pytest.LogCaptureFixture,
                                                        pointer: str | None, reason: str) -> None:
    for k in (1, 2, 3):
        save_k(store, k)
    (directory / "latest").unlink()
    if pointer is not None:
        (directory / "latest").write_text(pointer)
    with caplog.at_level(logging.WARNING):
        loaded = store.load_latest()
    assert loaded.sequence == 3
    assert [s.reason for s in loaded.skipped] == [reason]
    assert any(reason in r.getMessage() and str(directory / "latest") in r.getMessage()
               for r in caplog.records if r.levelno == logging.WARNING)



# -- leftovers of crashed writes; threads ------------------------------------------------------

def test_leftovers_of_a_crashed_write_are_ignored_then_cleaned(store: CheckpointStore, directory: Path) -> None:
    save_k(store, 1)
    save_k(store, 2)
    half = directory / ".tmp-ckpt-00000003-x1y2"
    shutil.copytree(directory / "ckpt-00000002", half)   # even complete-looking, a .tmp- is never loaded
    truncate(half)
    (directory / ".tmp-old-ckpt-00000001").mkdir()
    (directory / "latest.tmp").write_text("ckpt-000")
    assert_content(store.load_latest(), 2)
    assert store.load_latest().skipped == ()
    assert save_k(store, 3).name == "ckpt-00000003"
    assert sorted(p.name for p in directory.iterdir()) == [".lock", "ckpt-00000001", "ckpt-00000002",
                                                           "ckpt-00000003", "latest"]


def test_saves_from_worker_threads(store: CheckpointStore, directory: Path) -> None:
    errors: list[BaseException] = []

    def work(k: int) -> None:
        try:
            for i in range(3):
                save_k(store, 10 * k + i)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert checkpoint_dirs(directory) == ["ckpt-00000010", "ckpt-00000011", "ckpt-00000012"]
    loaded = store.load_latest()
    assert loaded.sequence == 12 and loaded.skipped == ()
    assert_content(loaded, loaded.meta["k"])


def test_measure_checkpoint_reports_the_paper_checkpoint(tmp_path: Path) -> None:
    figures = measure_checkpoint(tmp_path / "bench", repeats=1)
    assert set(figures["files"]) == {"manifest.json", "meta.json", "replay.npz", "weights.npz"}
    assert 8_000_000 < figures["bytes"] < 10_000_000 and figures["save_ms_median"] > 0
