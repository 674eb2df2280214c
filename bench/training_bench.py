"""Training figures (docs/design.md §8), measured in one run: each training loop's rate (sync and
pipelined, training/actor.py) against the env alone and against Stable-Baselines3's DQN on the
same perception and settings, and the projected time of a 100,000-step run in the faster loop."""

from __future__ import annotations

import csv
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from bench.report import Result, result
from hil_sim.world.env import ExplorationEnv
from training.config import TrainConfig
from training.sb3_baseline import train_sb3_dqn
from training.train import env_config, train

DEFAULT_THREADS = os.cpu_count() or 1   # torch's default on this VM; our trainer sets one for its process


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
    """Steps/s once learning runs: between the first episode logged after learning_starts and the
    last, from the log's cumulative rate (each row's time is its step over its steps_per_s), so a
    loop's start-up (the env worker's spawn and first reset) is in neither loop's figure."""
    with tempfile.TemporaryDirectory() as tmp:
        train(config, Path(tmp) / "run", progress=False)
        with open(Path(tmp) / "run" / "progress.csv", newline="") as fh:
            rows = [(int(r["step"]), float(r["steps_per_s"])) for r in csv.DictReader(fh)]
    after = [(step, step / rate) for step, rate in rows if step > config.learning_starts]
    if len(after) < 2:
        raise RuntimeError(f"the training bench needs two episodes after learning_starts, logged {len(after)}")
    (s0, t0), (s1, t1) = after[0], after[-1]
    return (s1 - s0) / (t1 - t0)


def _sb3_rate(config: TrainConfig, threads: int = DEFAULT_THREADS) -> float:
    """Stable-Baselines3's DQN on the same perception (training/sb3_baseline.py), its steps/s once
    learning runs, with torch on `threads` cores: every core by default (what a user of SB3 gets
    here; its env steps in the same process, so an update may use both cores)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.marks: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            if self.num_timesteps in (config.learning_starts + config.max_episode_steps, config.total_steps):
                self.marks.append((self.num_timesteps, time.perf_counter()))
            return True

    clock = Clock()
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        train_sb3_dqn(config, None, callback=clock)
    finally:
        torch.set_num_threads(before)
    (s0, t0), (s1, t1) = clock.marks
    return (s1 - s0) / (t1 - t0)


def run(quick: bool = False) -> list[Result]:
    # quick (the CLI test's smoke run): three logged episodes after learning starts, as the full
    # run has more of, and SB3 on one thread only (two threads thrash on a busy 2-core CI machine:
    # 4 steps/s were seen); the ratios are only meaningful from the full run
    steps, episode, starts = (600, 150, 150) if quick else (6_000, 500, 500)
    config = TrainConfig(total_steps=steps, learning_starts=starts, eval_every=0,
                         checkpoint_every=10**9, max_episode_steps=episode)
    # SB3 first (our trainer sets one thread for the process), on torch's default threads and on
    # one: the baseline is the faster, so the ratio is against SB3 at its best here
    thread_counts = (1,) if quick else tuple(sorted({1, DEFAULT_THREADS}))
    sb3_rates = {threads: _sb3_rate(config, threads) for threads in thread_counts}
    sb3_threads = max(sb3_rates, key=lambda t: sb3_rates[t])
    sb3 = sb3_rates[sb3_threads]
    sync = _loop_rate(config)
    pipelined = _loop_rate(replace(config, loop="pipelined"))
    env = _env_alone(config, 500 if quick else 4_000)
    return [
        *(result(f"SB3 DQN, {t} torch thread{'s' if t > 1 else ''}", rate, "steps/s", "env alone, one process", env)
          for t, rate in sb3_rates.items()),
        result("training loop, sync", sync, "steps/s", "env alone, one process", env),
        result("training loop, pipelined", pipelined, "steps/s", "env alone, one process", env),
        result("pipelined vs env alone (ratio)", pipelined / env, "x", f"env alone {env:.0f} steps/s", 1.0,
               ">= 0.78"),
        result("pipelined vs SB3 DQN (ratio)", pipelined / sb3, "x", f"SB3 DQN {sb3:.0f} steps/s ({sb3_threads} thr)",
               1.0, ">= 3"),
        result("pipelined vs sync (ratio)", pipelined / sync, "x", f"sync loop {sync:.0f} steps/s", 1.0),
        result("100k-step run, projected", 100_000 / pipelined, "s", "env alone for 100k steps", 100_000 / env,
               "<= 600"),
    ]
