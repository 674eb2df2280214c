"""Figure 6 summary and plot from run logs; the eval table with baselines; CLI refusals."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from training.sweep import binned, plot_figure6, run_dir, summarise

ROOT = Path(__file__).resolve().parents[1]


def fake_run(out: Path, memory: int, seed: int, slope: float) -> None:
    run = run_dir(out, memory, seed)
    run.mkdir(parents=True)
    with open(run / "progress.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["step", "episode_reward", "episode_length"])
        w.writeheader()
        for k in range(1, 41):
            w.writerow({"step": k * 250, "episode_reward": (slope * k + seed) * 250, "episode_length": 250})


def test_summary_means_and_bands(tmp_path):
    for seed in range(3):
        fake_run(tmp_path, 0, seed, 0.0)
        fake_run(tmp_path, 5, seed, 0.01)
    summary = summarise(tmp_path, [0, 5], [0, 1, 2], 10_000, bins=10)
    m0, m5 = summary["memory"]["0"], summary["memory"]["5"]
    assert m0["runs"] == 3 and m5["final_mean"] > m0["final_mean"]
    assert m0["ci95"][0] == pytest.approx(1.96 * 1.0 / np.sqrt(3), rel=1e-6)  # seeds 0, 1, 2: sd 1
    plot_figure6(summary, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_binned_leaves_empty_bins_nan():
    out = binned(np.array([1.0, 2.0, 9.0]), np.array([1.0, 3.0, 5.0]), np.array([0.0, 5.0, 10.0, 15.0]))
    assert out[0] == 2.0 and out[1] == 5.0 and np.isnan(out[2])


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mmqn_cli.main", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("args,needle", [
    (("sweep", "--memory", "4", "--plot-only"), "memory_frames = 4"),
    (("sweep", "--seeds", "1", "1", "--plot-only"), "--seeds"),
    (("sweep", "--coverage-first-map-seed", "5", "--plot-only"), "--coverage-first-map-seed 5: expected a held-out"),
    (("sweep", "--coverage-episodes", "-1", "--plot-only"), "--coverage-episodes -1"),
    (("eval", "missing.onnx"), "missing.onnx"),
    (("eval", "--families", "castle"), "castle"),
    (("train", "--gamma", "-0.5"), "gamma"),
    (("train", "--resume"), "--resume"),
])
def test_cli_refusals_are_one_line(args, needle, tmp_path):
    out = run_cli(*args, *(("--out", str(tmp_path / "o")) if args[0] == "sweep" else ()))
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr and "Traceback" not in out.stderr


def test_eval_runs_the_baselines(tmp_path):
    out = run_cli("eval", "--episodes", "1", "--steps", "40", "--families", "rooms", "--out", str(tmp_path / "e.json"))
    assert out.returncode == 0, out.stderr
    assert "random" in out.stdout and "reactive" in out.stdout and (tmp_path / "e.json").is_file()


def test_sb3_sees_the_same_state_and_passes_its_checker():
    from stable_baselines3.common.env_checker import check_env

    from training.config import TrainConfig
    from training.sb3_baseline import PerceptionStateEnv

    env = PerceptionStateEnv(TrainConfig(max_episode_steps=50))
    try:
        check_env(env, warn=True)
        state, _ = env.reset(seed=0)
        assert state.shape == (400,) and np.all((state >= 0) & (state <= 1))
    finally:
        env.close()


def test_sb3_reference_trains_and_is_evaluated(tmp_path):
    from training.config import TrainConfig
    from training.eval_policies import evaluate
    from training.sb3_baseline import sb3_candidate, train_sb3_dqn

    config = TrainConfig(total_steps=120, learning_starts=64, hidden=(16,), max_episode_steps=60)
    train_sb3_dqn(config, tmp_path / "sb3.zip")
    rows = evaluate([sb3_candidate(tmp_path / "sb3.zip", 5)], episodes=1, steps=30, families=("rooms",))
    assert [r["policy"] for r in rows] == ["SB3 DQN (memory 5)"] * 2
