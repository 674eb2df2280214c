"""The robot's checkpoint store (docs/design.md §7): round trip, keep 3, the latest pointer, every
kind of damage detected, logged and skipped, allow_pickle=False, and failed saves that
leave what was saved before intact."""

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


@pytest.fixture
def directory(tmp_path: Path) -> Path:
    return tmp_path / "checkpoints"


@pytest.fixture
def store(directory: Path) -> CheckpointStore:
    return new_store(directory)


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


# -- damage: detected, named in the log, skipped ----------------------------------------------

def truncate(path: Path) -> None:
    data = (path / "weights.npz").read_bytes()
    (path / "weights.npz").write_bytes(data[: len(data) // 2])


def flip_byte(name: str):
    def damage(path: Path) -> None:
        data = bytearray((path / name).read_bytes())
        data[len(data) // 2] ^= 0x01
        (path / name).write_bytes(bytes(data))
    return damage


def remove(name: str):
    def damage(path: Path) -> None:
        (path / name).unlink()
    return damage


def rewrite_manifest(**changes):
    def damage(path: Path) -> None:
        manifest = json.loads((path / "manifest.json").read_text())
        manifest.update(changes)
        (path / "manifest.json").write_text(json.dumps(manifest))
    return damage


def overwrite(name: str, data: bytes):
    def damage(path: Path) -> None:
        (path / name).write_bytes(data)
    return damage


DAMAGE = {
    "truncated file": (truncate, "weights.npz has "),
    "flipped byte in an array file": (flip_byte("replay.npz"), "replay.npz: sha256 "),
    "flipped byte in meta": (flip_byte("meta.json"), "meta.json: sha256 "),
    "missing manifest": (remove("manifest.json"), "manifest.json is missing"),
    "missing file": (remove("replay.npz"), "replay.npz is missing"),
    "manifest not JSON": (overwrite("manifest.json", b'{"format_version": 1, "mod'), "manifest.json is not valid JSON"),
    "manifest not an object": (overwrite("manifest.json", b"[1, 2]"), "manifest.json: expected a JSON object"),
    "manifest of another model": (rewrite_manifest(model_id="other-model"),
                                  f"model id 'other-model' does not match this controller's '{MODEL}'"),
    "manifest from a newer format": (rewrite_manifest(format_version=2),
                                     "format version 2 is newer than this controller's 1"),
    "manifest of another memory size": (rewrite_manifest(memory_frames=3),
                                        "made with memory_frames = 3, this controller runs memory_frames = 5"),
    "manifest of another sequence": (rewrite_manifest(sequence=2), "sequence 2 does not match the directory's 3"),
    "manifest without meta": (rewrite_manifest(files={}), "expected a files table naming meta.json"),
    "manifest naming a path": (rewrite_manifest(files={"meta.json": {"size": 1, "sha256": "0" * 64},
                                                       "../x.npz": {"size": 1, "sha256": "0" * 64}}),
                               "file name '../x.npz' is not a checkpoint file name"),
}


@pytest.mark.parametrize("kind", DAMAGE)
def test_damage_is_named_in_the_log_and_skipped(store: CheckpointStore, directory: Path,
                                                caplog: pytest.LogCaptureFixture, kind: str) -> None:
    damage, reason = DAMAGE[kind]
    for k in (1, 2, 3):
        save_k(store, k)
    damage(directory / "ckpt-00000003")
    with caplog.at_level(logging.WARNING):
        loaded = store.load_latest()
    assert loaded is not None and loaded.sequence == 2
    assert_content(loaded, 2)
    [skipped] = loaded.skipped
    assert skipped.path == directory / "ckpt-00000003" and reason in skipped.reason
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(directory / "ckpt-00000003") in m and reason in m for m in warnings), warnings


@pytest.mark.parametrize(("maker", "reason"), [
    ({"model_id": "other-model"}, "model id 'other-model' does not match"),
    ({"memory_frames": 3}, "made with memory_frames = 3, this controller runs memory_frames = 5"),
    ({"format_version": 2}, "format version 2 is newer than this controller's 1"),
])
def test_checkpoints_made_by_another_controller_are_skipped(store: CheckpointStore, directory: Path,
                                                            maker: dict, reason: str) -> None:
    save_k(store, 1)
    save_k(new_store(directory, **maker), 2)   # really written by the other configuration
    loaded = store.load_latest()
    assert loaded.sequence == 1 and reason in loaded.skipped[0].reason
    assert_content(loaded, 1)


def test_a_file_in_place_of_a_checkpoint_is_skipped(store: CheckpointStore, directory: Path) -> None:
    save_k(store, 1)
    (directory / "ckpt-00000002").write_bytes(b"not a directory")
    (directory / "latest").write_text("ckpt-00000002\n")
    loaded = store.load_latest()
    assert loaded.sequence == 1 and loaded.skipped[0].reason == "not a directory"


def test_falls_back_over_several_damaged_checkpoints(store: CheckpointStore, directory: Path) -> None:
    for k in (1, 2, 3):
        save_k(store, k)
    truncate(directory / "ckpt-00000003")
    remove("manifest.json")(directory / "ckpt-00000002")
    loaded = store.load_latest()
    assert loaded.sequence == 1
    assert [s.path.name for s in loaded.skipped] == ["ckpt-00000003", "ckpt-00000002"]


def test_none_valid_returns_none_and_says_why(store: CheckpointStore, directory: Path,
                                              caplog: pytest.LogCaptureFixture) -> None:
    for k in (1, 2):
        save_k(store, k)
    truncate(directory / "ckpt-00000001")
    flip_byte("meta.json")(directory / "ckpt-00000002")
    with caplog.at_level(logging.WARNING):
        assert store.load_latest() is None
    assert any("no valid checkpoint in" in r.getMessage() and "all 2 skipped" in r.getMessage()
               for r in caplog.records)


def test_no_checkpoint_is_not_an_error(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO):
        assert new_store(tmp_path / "missing").load_latest() is None
        (tmp_path / "empty").mkdir()
        assert new_store(tmp_path / "empty").load_latest() is None
    assert "does not exist" in caplog.text and "holds none" in caplog.text


# -- nothing is ever unpickled --------------------------------------------------------------

class _Trap:
    """Unpickling this touches a file: the test sees whether anything was unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def plant(path: Path, name: str, data: bytes) -> None:
    """Put a file in a checkpoint with a manifest that vouches for it (as an attacker would)."""
    (path / name).write_bytes(data)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"][name] = {"size": len(data), "sha256": sha256_hex(data)}
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_object_arrays_are_refused_not_unpickled(store: CheckpointStore, directory: Path, tmp_path: Path) -> None:
    import io
    import pickle

    marker = tmp_path / "unpickled"
    save_k(store, 1)
    save_k(store, 2)
    buffer = io.BytesIO()
    np.savez(buffer, weights=np.array([_Trap(marker)], dtype=object))
    plant(directory / "ckpt-00000002", "weights.npz", buffer.getvalue())
    save_k(store, 3)
    plant(directory / "ckpt-00000003", "weights.npz", pickle.dumps(_Trap(marker)))
    loaded = store.load_latest()
    assert loaded.sequence == 1 and not marker.exists()
    reasons = [s.reason for s in loaded.skipped]
    assert [s.path.name for s in loaded.skipped] == ["ckpt-00000003", "ckpt-00000002"]
    assert reasons == ["weights.npz: holds pickled data (an object array or a pickle), refused by "
                       "np.load(allow_pickle=False); never unpickled"] * 2


def test_a_single_npy_in_place_of_an_npz_is_refused(store: CheckpointStore, directory: Path) -> None:
    import io

    save_k(store, 1)
    save_k(store, 2)
    buffer = io.BytesIO()
    np.save(buffer, np.zeros(3))
    plant(directory / "ckpt-00000002", "replay.npz", buffer.getvalue())
    loaded = store.load_latest()
    assert loaded.sequence == 1 and "expected an .npz archive" in loaded.skipped[0].reason


@pytest.mark.parametrize(("groups", "meta", "error", "message"), [
    ({"weights": {"w": np.array([object()], dtype=object)}}, {}, TypeError, "holds Python objects"),
    ({"weights": {"w": [1.0, 2.0]}}, {}, TypeError, "expected a numpy array, found list"),
    ({"weights": {"file": np.zeros(2)}}, {}, ValueError, "non-empty array name"),
    ({"Weights/x": {"w": np.zeros(2)}}, {}, ValueError, "group name 'Weights/x'"),
    ({"weights": {"w": np.zeros(2)}}, {"rng": (1, 2)}, ValueError, "does not read back equal"),
    ({"weights": {"w": np.zeros(2)}}, {"eps": float("nan")}, ValueError, "expected JSON data"),
    ({"weights": {"w": np.zeros(2)}}, {"step": np.int64(3)}, ValueError, "expected JSON data"),
])
def test_data_that_would_not_read_back_is_refused_before_writing(store: CheckpointStore, directory: Path,
                                                                 groups, meta, error, message) -> None:
    with pytest.raises(error, match=message):
        store.save(groups, meta)
    assert not directory.exists()


@pytest.mark.parametrize("kwargs", [{"keep": 0}, {"memory_frames": -1}, {"model_id": ""}, {"format_version": 0}])
def test_bad_arguments_are_programming_errors(tmp_path: Path, kwargs: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        new_store(tmp_path, **kwargs)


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
