"""The trainer's own checkpoint: weights, optimizer, replay, RNG and counters.

A directory of .npz files (loaded with allow_pickle=False) and a state.json, written to a
temporary directory and renamed into place, so an interrupted write never leaves half a
checkpoint where the last good one was.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import UserInputError

FORMAT_VERSION = 1


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())


def save_checkpoint(directory: Path, *, weights: dict[str, np.ndarray], optimizer: dict[str, np.ndarray],
                    replay: dict[str, np.ndarray], state: dict[str, Any]) -> None:
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        _save_npz(tmp / "weights.npz", weights)
        _save_npz(tmp / "optimizer.npz", optimizer)
        _save_npz(tmp / "replay.npz", replay)
        with open(tmp / "state.json", "w") as fh:
            json.dump({"format_version": FORMAT_VERSION, **state}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        old = directory.with_name(directory.name + ".old")
        if directory.exists():
            if old.exists():
                shutil.rmtree(old)
            os.replace(directory, old)
        os.replace(tmp, directory)
        if old.exists():
            shutil.rmtree(old)
        fd = os.open(directory.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


STATE_KEYS = ("step", "episode", "rng", "torch_rng", "config")
ARRAY_FILES = ("weights.npz", "optimizer.npz", "replay.npz")


def _damaged(path: Path, expected: str, error: BaseException) -> UserInputError:
    detail = " ".join(str(error).split())[:120] or type(error).__name__
    return UserInputError(f"{path}: expected {expected}, found a damaged file ({detail})")


def _read_state(path: Path) -> dict[str, Any]:
    try:
        state = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as error:   # json.JSONDecodeError is a ValueError
        raise _damaged(path, "the checkpoint's JSON state", error) from None
    if not isinstance(state, dict):
        raise UserInputError(f"{path}: expected a JSON object, found {type(state).__name__}")
    if state.get("format_version") != FORMAT_VERSION:
        raise UserInputError(f"{path.parent}: checkpoint format {state.get('format_version')!r}: "
                             f"expected {FORMAT_VERSION}")
    missing = [key for key in STATE_KEYS if key not in state]
    if missing:
        raise UserInputError(f"{path}: expected the keys {list(STATE_KEYS)}, found {missing} missing")
    if not isinstance(state["step"], int) or isinstance(state["step"], bool) or state["step"] < 0:
        raise UserInputError(f"{path}: step {state['step']!r}: expected an integer >= 0")
    return state


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array read in full (a truncated or garbled archive fails here, not mid-run)."""
    if not path.is_file():
        raise UserInputError(f"{path}: expected a checkpoint file, found none")
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):   # a single .npy loads as an array
            raise ValueError("a single array, not an .npz archive")
        try:
            return {k: data[k] for k in data.files}
        finally:
            data.close()
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as error:
        raise _damaged(path, "an .npz archive of arrays", error) from None


def load_checkpoint(directory: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray],
                                               dict[str, np.ndarray], dict[str, Any]]:
    """The checkpoint, or a UserInputError naming the damaged or missing file."""
    directory = Path(directory)
    if not (directory / "state.json").is_file():
        old = directory.with_name(directory.name + ".old")
        if (old / "state.json").is_file():  # a crash between the two renames
            directory = old
        else:
            raise UserInputError(f"{directory}: expected a training checkpoint (state.json), found none")
    state = _read_state(directory / "state.json")
    weights, optimizer, replay = (_read_npz(directory / name) for name in ARRAY_FILES)
    return weights, optimizer, replay, state


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return rng.bit_generator.state


def restore_rng(state: dict[str, Any]) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
