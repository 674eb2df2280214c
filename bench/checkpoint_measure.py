"""What a checkpoint costs on the robot (bench/learning_bench.py, docs/checkpoints.md): the
paper's checkpoint (a full replay, the network with Adam's moments) saved and loaded through
the real CheckpointStore, and the control tick's longest gap while it saves."""

from __future__ import annotations

import io
import os
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.random_model import PAPER_LAYERS, random_weights
from controller.checkpoint.format import encode_npz, sha256_hex
from controller.checkpoint.store import CheckpointStore
from controller.learning.learner import NumpyDQN
from controller.learning.replay import FrameReplay


def paper_checkpoint(rng: np.random.Generator) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """What the robot saves with memory 5: a full replay of 10,000 frames and the paper
    network's online and target weights with Adam's two moments (float32)."""
    learner = NumpyDQN(random_weights(400, PAPER_LAYERS, int(rng.integers(2 ** 31))))
    for moments in (learner.m, learner.v):   # a learner that has trained: moments are not zeros
        for pair in moments:
            for a in pair:
                a[...] = rng.random(a.shape, dtype=np.float32)
    replay = FrameReplay(10_000, 5)
    def depth() -> np.ndarray:
        return rng.uniform(0.5, 5.0, 80).astype(np.float32)

    replay.start_episode(depth())
    for step in range(1, 10_000 + 1):
        replay.add(int(rng.integers(3)), float(rng.normal()), depth(), terminated=step % 500 == 0)
        if step % 500 == 0:
            replay.start_episode(depth())
    meta = {"steps": 10_000, "epsilon_step": 10_000, "mode": "EXPLORING",
            "rng": rng.bit_generator.state}
    return {"weights": learner.get_state(), "replay": replay.get_state()}, meta


def measure_checkpoint(directory: str | os.PathLike[str], repeats: int = 5) -> dict[str, Any]:
    """Save the paper checkpoint `repeats` times in `directory` (keep 3) and load it back:
    median/max save time (encode, hash, write, fsync, rename, pointer), median load time,
    bytes on disk, the in-memory share (encode and hash once), and what
    np.savez_compressed would give instead."""
    rng = np.random.default_rng(0)
    groups, meta = paper_checkpoint(rng)
    store = CheckpointStore(directory, "measure", 5)
    save_s, load_s = [], []
    path = Path(directory)
    for _ in range(repeats):
        t0 = time.perf_counter()
        path = store.save(groups, meta)
        save_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        store.load_latest()
        load_s.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for arrays in groups.values():
        sha256_hex(encode_npz(arrays))
    encode_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compressed = 0
    for arrays in groups.values():
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        compressed += buffer.tell()
    compress_s = time.perf_counter() - t0
    files = {p.name: p.stat().st_size for p in sorted(path.iterdir())}
    idle_gap = _longest_tick_gap_ms(lambda: time.sleep(0.2))
    saving_gap = _longest_tick_gap_ms(lambda: store.save(groups, meta))
    return {"tick_gap_ms_idle": idle_gap, "tick_gap_ms_while_saving": saving_gap,
            "save_ms_median": 1e3 * statistics.median(save_s), "save_ms_max": 1e3 * max(save_s),
            "load_ms_median": 1e3 * statistics.median(load_s), "bytes": sum(files.values()),
            "files": files, "encode_and_hash_ms": 1e3 * encode_s, "npz_compressed_bytes": compressed,
            "compress_ms": 1e3 * compress_s, "repeats": repeats}


def _longest_tick_gap_ms(work: Any, tick_s: float = 0.001) -> float:
    """The longest gap between 1 ms ticks of this thread while `work` runs on a worker
    thread: how long a save can hold the control loop up (through the GIL)."""
    worker = threading.Thread(target=work)
    longest, last = 0.0, time.perf_counter()
    worker.start()
    while worker.is_alive():
        time.sleep(tick_s)
        now = time.perf_counter()
        longest, last = max(longest, now - last - tick_s), now
    worker.join()
    return 1e3 * longest
