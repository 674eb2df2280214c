"""Saves checkpoints in a loop until it is killed: the writer that test_checkpoint_crash SIGKILLs.

Usage: python tests/checkpoint_crash_writer.py DIRECTORY

Prints `ready` once imported, then `saved ckpt-N` after each save returns. Checkpoint N's
arrays and meta are all derived from N (see `content`), so a load that mixed files of two
saves, or took a half-written one, is seen at once. About 300 KB in three files: a save is a
few milliseconds, so random kills land before, inside and after writes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `controller` importable from the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller.checkpoint.format import checkpoint_name
from controller.checkpoint.store import CheckpointStore

MODEL_ID = "crash-test-model"
MEMORY_FRAMES = 5


def content(sequence: int) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
    weights = {"online.fc0.weight": np.full((128, 256), sequence, dtype=np.float32),
               "online.fc0.bias": np.arange(128, dtype=np.float32) + sequence,
               "steps": np.array(sequence, dtype=np.int64)}
    replay = {"frames": np.full((512, 80), sequence, dtype=np.float32),
              "actions": np.full(512, sequence % 3, dtype=np.int64),
              "counters": np.array([sequence, 0, 512, 5, 80], dtype=np.int64)}
    meta = {"sequence": sequence, "epsilon_step": 7 * sequence, "mode": "EXPLORING",
            "rng": np.random.default_rng(sequence).bit_generator.state}
    return {"weights": weights, "replay": replay}, meta


def main(directory: Path) -> None:
    store = CheckpointStore(directory, MODEL_ID, MEMORY_FRAMES)
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    while True:
        # the only writer: the store gives the next number, so the content can say it
        sequence = max(store.sequences(), default=0) + 1
        path = store.save(*content(sequence))
        if path.name != checkpoint_name(sequence):
            sys.stdout.write(f"error: saved {path.name}, expected {checkpoint_name(sequence)}\n")
            sys.stdout.flush()
            sys.exit(3)
        sys.stdout.write(f"saved {path.name}\n")  # one write: a kill never leaves half a line
        sys.stdout.flush()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
