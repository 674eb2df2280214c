"""On-robot learning figures (docs/design.md §8): the numpy online update of batch 32 against
torch's update of the same network in the same run; the control step's p99 with the
learner working beside it against the same runtime with learning off (alternating blocks,
at 50 Hz so the worker is busy); a checkpoint with a full replay."""

from __future__ import annotations

import tempfile

import numpy as np

from bench.checkpoint_measure import measure_checkpoint
from bench.learning_step import measure_learning_step
from bench.random_model import random_weights
from bench.report import Result, result, timings
from controller.learning.learner import NumpyDQN
from controller.learning.replay import Batch

WIDTH = 400


def _batches(rng: np.random.Generator, count: int = 16) -> list[Batch]:
    return [Batch(rng.uniform(0, 1, (32, WIDTH)).astype(np.float32), rng.integers(0, 3, 32),
                  rng.normal(0, 1, 32).astype(np.float32), rng.uniform(0, 1, (32, WIDTH)).astype(np.float32),
                  np.zeros(32, np.float32)) for _ in range(count)]


def _torch_update(weights, batches):
    import torch

    from training.dqn import QNetwork, dqn_update

    torch.set_num_threads(1)
    q, target = QNetwork(WIDTH, (512, 256)), QNetwork(WIDTH, (512, 256))
    q.load_numpy_weights(weights)
    target.load_numpy_weights(weights)
    optimizer = torch.optim.Adam(q.parameters(), lr=2.5e-4)
    k = iter(range(10**9))
    return lambda: dqn_update(q, target, optimizer, batches[next(k) % len(batches)], 0.99, 1.0, 10.0)


def run(quick: bool = False) -> list[Result]:
    n = 50 if quick else 300
    weights = random_weights(WIDTH)
    batches = _batches(np.random.default_rng(0))
    learner = NumpyDQN(weights)
    k = iter(range(10**9))
    ours = timings(lambda: learner.update(batches[next(k) % len(batches)]), n, warmup=10)
    theirs = timings(_torch_update(weights, batches), n, warmup=10)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = measure_checkpoint(tmp, repeats=3 if quick else 5)
    step = measure_learning_step(steps=400 if quick else 2000)
    ms = 1e3
    return [
        result("online update batch32 p50", float(np.median(ours)) * ms, "ms", "torch update, 1 thread",
               float(np.median(theirs)) * ms, "<= 3"),
        result("checkpoint write (full replay)", ckpt["save_ms_median"], "ms", "load with verification",
               ckpt["load_ms_median"]),
        result("checkpoint size (full replay)", ckpt["bytes"] / 1e6, "MB", "np.savez_compressed",
               ckpt["npz_compressed_bytes"] / 1e6),
        result("control step p99 while learning", step["learning"]["p99_us"], "us",
               "the same runtime, learning off", step["not_learning"]["p99_us"]),
        result("control tick gap while saving", ckpt["tick_gap_ms_while_saving"], "ms", "idle tick gap",
               ckpt["tick_gap_ms_idle"]),
    ]
