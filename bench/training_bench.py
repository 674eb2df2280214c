"""Training figures (docs/design.md §8): the whole training loop's rate against the env alone,
and the projected time of a 100,000-step run on this machine."""

from __future__ import annotations

import csv
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.report import Result, result
from hil_sim.world.env import ExplorationEnv
from training.config import TrainConfig
from training.train import env_config, train


def _env_alone(config: TrainConfig, steps: int) -> float:
    env = ExplorationEnv(env_config(config))
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for a in rng.integers(0, 3, size=steps):
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t0)
    finally:
        env.close()


def _loop_rate(config: TrainConfig) -> float:
    """Steps/s once learning runs: from the episode log, after learning_starts."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train(config, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - t0
        with open(Path(tmp) / "run" / "progress.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    if not rows:
        return config.total_steps / wall
    return float(rows[-1]["steps_per_s"])  # the loop's own rate, without process start-up


def run(quick: bool = False) -> list[Result]:
    steps = 2_000 if quick else 6_000
    config = TrainConfig(total_steps=steps, learning_starts=500, eval_every=0, checkpoint_every=10**9,
                         max_episode_steps=500)
    loop = _loop_rate(config)
    env = _env_alone(config, 2_000 if quick else 4_000)
    return [
        result("training loop (learning on)", loop, "steps/s", "env alone, one process", env),
        result("100k-step run, projected", 100_000 / loop, "s", "env alone for 100k steps", 100_000 / env,
               "<= 600"),
    ]
