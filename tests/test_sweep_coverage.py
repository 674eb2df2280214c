"""The sweep's coverage on validation maps (training/sweep_coverage.py): each finished run's
final network exported and evaluated as `mmqn eval` evaluates a model, once per setting; a
sweep resumed with coverage measures the runs it trained without, and trains nothing again."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import pytest

from training.config import TrainConfig
from training.eval_policies import evaluate, onnx_candidate
from training.sweep import final_table, plot_figure6, run_dir, run_sweep, summarise
from training.sweep_coverage import COVERAGE_FILE, MODEL_FILE, CoverageSpec, measured

TINY = TrainConfig(total_steps=300, learning_starts=64, batch_size=32, replay_size=500, hidden=(16, 8),
                   eval_every=0, checkpoint_every=100, max_episode_steps=100, families=("rooms",))


def test_a_resumed_sweep_measures_its_finished_runs_once_per_setting(tmp_path):
    out = tmp_path / "sweep"
    said: list[str] = []
    run_sweep(TINY, [0], [0], out, progress=False, say=said.append)   # reward only, as before coverage
    run = run_dir(out, 0, 0)
    assert len(said) == 1 and said[0].startswith("m0_s0: finished, 300 steps (") and "coverage" not in said[0]
    assert not (run / COVERAGE_FILE).exists()
    trained = (run / "progress.csv").read_text(), (run / "checkpoint" / "weights.npz").read_bytes()

    spec = CoverageSpec(episodes=2, steps=30)
    run_sweep(TINY, [0], [0], out, progress=False, coverage=spec, say=said.append)
    assert len(said) == 1     # trained before: measured, and nothing said of training it
    assert ((run / "progress.csv").read_text(), (run / "checkpoint" / "weights.npz").read_bytes()) == trained
    data = measured(run, spec)
    assert data is not None and data["spec"] == {"episodes": 2, "steps": 30, "first_map_seed": 10_040}
    # the figures are mmqn eval's for the exported model on the same maps, behind the shield
    candidate = replace(onnx_candidate(run / MODEL_FILE), shield_modes=(True,))
    row = evaluate([candidate], 2, 30, map_seeds=range(10_040, 10_100))[0]
    assert data["coverage"] == row["coverage"] and data["collisions_per_1000"] == row["collisions_per_1000"]

    written = (run / COVERAGE_FILE).stat().st_mtime_ns
    run_sweep(TINY, [0], [0], out, progress=False, coverage=spec)      # measured: nothing to do
    assert (run / COVERAGE_FILE).stat().st_mtime_ns == written
    other = CoverageSpec(episodes=1, steps=30, first_map_seed=10_041)
    run_sweep(TINY, [0], [0], out, progress=False, coverage=other)     # another setting: measured again
    assert measured(run, other) is not None and measured(run, spec) is None

    with warnings.catch_warnings():   # bins no episode of this short run ends in are NaN, and say so
        warnings.simplefilter("ignore", RuntimeWarning)
        summary = summarise(out, [0], [0], TINY.total_steps, coverage=other)
    validation = summary["memory"]["0"]["validation"]
    assert validation["runs"] == 1 and validation["coverage"]["per_seed"] == [measured(run, other)["coverage"]]
    assert any(line.startswith("validation coverage") for line in final_table(summary))
    plot_figure6(summary, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


def test_a_run_trained_without_the_commitment_is_measured_without_it(tmp_path, monkeypatch):
    import training.sweep as sweep

    seen: list[bool] = []
    monkeypatch.setattr(sweep, "measure", lambda run, spec, commit_turns: seen.append(commit_turns))
    run_sweep(replace(TINY, turn_commitment=False, total_steps=100, learning_starts=40), [0], [0], tmp_path,
              progress=False, coverage=CoverageSpec(episodes=1, steps=10))
    assert seen == [False]


@pytest.mark.parametrize("text", ["{not json", json.dumps([1, 2]), json.dumps({"coverage": 0.3})])
def test_an_unreadable_or_foreign_coverage_file_is_measured_again(tmp_path, text):
    (tmp_path / COVERAGE_FILE).write_text(text)
    assert measured(tmp_path, CoverageSpec()) is None


def test_the_cli_default_first_map_is_the_validation_maps():
    import argparse

    from hil_sim.world.maps import VALIDATION_SEEDS
    from mmqn_cli.sweep import add_arguments, coverage_spec

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert coverage_spec(parser.parse_args([])) == CoverageSpec(20, 1500, VALIDATION_SEEDS.start)
    assert coverage_spec(parser.parse_args(["--coverage-episodes", "0"])) is None


@pytest.mark.slow
def test_the_sweep_command_prints_and_plots_the_coverage_beside_the_reward(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "mmqn_cli.main", "sweep", "--memory", "0", "--seeds", "0", "--steps", "1200",
           "--coverage-episodes", "1", "--coverage-steps", "20", "--no-progress", "--out", str(out)]
    done = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr
    assert "validation coverage (shield on; 1 episodes x 20 steps, maps from 10040" in done.stdout
    assert "sweep (local backend): 1 trials," in done.stdout
    figure = json.loads((out / "figure6.json").read_text())
    assert figure["memory"]["0"]["validation"]["runs"] == 1
    assert (out / "figure6.png").read_bytes()[:4] == b"\x89PNG"
