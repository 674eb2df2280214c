"""The robot's checkpoint store (docs/design.md §7): every kind of damage detected, logged and skipped,
and allow_pickle=False: nothing on disk is ever unpickled."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from controller.checkpoint.format import sha256_hex
from controller.checkpoint.store import CheckpointStore
from tests.checkpoint_helpers import (
    MODEL,
    assert_content,
    new_store,
    save_k,
    truncate,
)

# -- damage: detected, named in the log, skipped ----------------------------------------------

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
