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


def load_checkpoint(directory: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray],
                                               dict[str, np.ndarray], dict[str, Any]]:
    directory = Path(directory)
    if not (directory / "state.json").is_file():
        old = directory.with_name(directory.name + ".old")
        if (old / "state.json").is_file():  # a crash between the two renames
            directory = old
        else:
            raise UserInputError(f"{directory}: expected a training checkpoint (state.json), found none")
    state = json.loads((directory / "state.json").read_text())
    if state.get("format_version") != FORMAT_VERSION:
        raise UserInputError(f"{directory}: checkpoint format {state.get('format_version')!r}: "
                             f"expected {FORMAT_VERSION}")
    arrays = []
    for name in ("weights.npz", "optimizer.npz", "replay.npz"):
        with np.load(directory / name, allow_pickle=False) as data:
            arrays.append({k: data[k] for k in data.files})
    return arrays[0], arrays[1], arrays[2], state


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return rng.bit_generator.state


def restore_rng(state: dict[str, Any]) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
