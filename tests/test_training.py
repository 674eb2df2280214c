"""Training: config checks, the DQN update, a seeded short run, resume, Ctrl-C, export parity."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from controller.learning.replay import Batch
from controller.policy.contract import ModelError
from controller.policy.onnx_policy import QPolicy
from tests.process_helpers import group_gone
from training.config import TrainConfig, TrainConfigError
from training.dqn import QNetwork, td_loss
from training.export import export, load_run
from training.train import train

ROOT = Path(__file__).resolve().parents[1]
TINY = TrainConfig(total_steps=240, learning_starts=64, batch_size=32, replay_size=500, hidden=(16, 8),
                   eval_every=0, checkpoint_every=100, max_episode_steps=90, families=("rooms", "cluttered"))


@pytest.mark.parametrize("kwargs,needle", [
    ({"gamma": -0.1}, "gamma"), ({"gamma": 1.0}, "gamma"), ({"memory_frames": 4}, "memory_frames"),
    ({"replay_size": 16}, "replay_size"), ({"learning_starts": 8}, "learning_starts"),
    ({"learning_rate": 0.0}, "learning_rate"), ({"families": ("castle",)}, "families"),
])
def test_bad_config_is_refused_before_any_work(kwargs, needle):
    with pytest.raises(TrainConfigError, match=needle):
        TrainConfig(**kwargs)


def test_td_loss_matches_a_hand_computation():
    torch.manual_seed(0)
    q, target = QNetwork(8, (4,)), QNetwork(8, (4,))
    rng = np.random.default_rng(0)
    batch = Batch(rng.random((5, 8), dtype=np.float32), np.array([0, 1, 2, 0, 1]),
                  rng.random(5, dtype=np.float32), rng.random((5, 8), dtype=np.float32),
                  np.array([0, 0, 1, 0, 0], dtype=np.float32))
    with torch.no_grad():
        q_sa = q(torch.from_numpy(batch.states)).numpy()[np.arange(5), batch.actions]
        best = target(torch.from_numpy(batch.next_states)).numpy().max(axis=1)
    y = batch.rewards + 0.9 * best * (1 - batch.terminated)
    d = q_sa - y
    huber = np.where(np.abs(d) <= 1.0, 0.5 * d * d, np.abs(d) - 0.5).mean()
    assert td_loss(q, target, batch, 0.9, 1.0).item() == pytest.approx(huber, rel=1e-5)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "tiny"
    result = train(TINY, run, progress=False)
    return run, result


def test_short_run_logs_checkpoints_and_is_seeded(tiny_run, tmp_path):
    run, result = tiny_run
    assert result.steps == TINY.total_steps and not result.interrupted
    assert (run / "checkpoint" / "state.json").is_file() and (run / "progress.csv").read_text().count("\n") >= 2
    again = train(TINY, tmp_path / "again", progress=False)
    assert again.steps == TINY.total_steps
    _, q1, _ = load_run(run)
    _, q2, _ = load_run(tmp_path / "again")
    for a, b in zip(q1.numpy_weights(), q2.numpy_weights(), strict=False):
        np.testing.assert_array_equal(a[0], b[0])


def test_resume_continues_from_the_checkpoint(tiny_run, tmp_path):
    import shutil

    run, _ = tiny_run
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    longer = replace(TINY, total_steps=300)
    result = train(longer, copy, resume=True, progress=False)
    assert result.steps == 300
    with pytest.raises(ValueError, match="another config"):
        train(replace(TINY, gamma=0.5), copy, resume=True, progress=False)


def test_export_parity_and_the_controller_accepts_it(tiny_run, tmp_path):
    run, _ = tiny_run
    report = export(run, tmp_path / "m.onnx")
    assert report.random_max_abs <= 1e-5 and report.recorded_max_abs <= 1e-5
    from controller.core.config import ControllerConfig

    policy = QPolicy.load(tmp_path / "m.onnx", ControllerConfig(memory_frames=5).expected_contract())
    assert policy.metadata.model_id == report.model_id
    with pytest.raises(ModelError):
        QPolicy.load(tmp_path / "m.onnx", ControllerConfig(memory_frames=3).expected_contract())
    with pytest.raises(ValueError, match="directory"):
        export(run, tmp_path)


@pytest.mark.slow
def test_sigterm_to_the_group_saves_a_checkpoint_and_says_how_to_resume(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "mmqn_cli.main", "train", "--steps", "100000", "--learning-starts", "64",
           "--hidden", "16", "--eval-every", "0", "--no-progress", "--out", str(out)]
    # A new session, and SIGTERM to its whole process group, as systemd or a batch scheduler stops
    # a job: the env worker gets it too. (Ctrl-C takes the same path, StopRequest and
    # worker_signals: the pipelined loop's test sends it, tests/test_training_loops.py.)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    try:
        deadline = time.time() + 120
        while not (out / "progress.csv").exists() and time.time() < deadline:
            time.sleep(0.5)
        time.sleep(3.0)
        os.killpg(proc.pid, signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
        assert group_gone(proc.pid, 10.0), "a worker outlived the run"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "resume with: mmqn train --out" in stdout
    assert (out / "checkpoint" / "state.json").is_file()


def test_double_dqn_target_uses_the_online_argmax():
    torch.manual_seed(1)
    q, target = QNetwork(6, (4,)), QNetwork(6, (4,))
    rng = np.random.default_rng(1)
    batch = Batch(rng.random((4, 6), dtype=np.float32), np.array([0, 1, 2, 1]), rng.random(4, dtype=np.float32),
                  rng.random((4, 6), dtype=np.float32), np.zeros(4, dtype=np.float32))
    with torch.no_grad():
        q_sa = q(torch.from_numpy(batch.states)).numpy()[np.arange(4), batch.actions]
        choice = q(torch.from_numpy(batch.next_states)).numpy().argmax(axis=1)
        value = target(torch.from_numpy(batch.next_states)).numpy()[np.arange(4), choice]
    d = q_sa - (batch.rewards + 0.9 * value)
    huber = np.where(np.abs(d) <= 1.0, 0.5 * d * d, np.abs(d) - 0.5).mean()
    assert td_loss(q, target, batch, 0.9, 1.0, double=True).item() == pytest.approx(huber, rel=1e-5)


def test_n_step_discounts_replace_gamma_in_the_target():
    torch.manual_seed(2)
    q, target = QNetwork(6, (4,)), QNetwork(6, (4,))
    rng = np.random.default_rng(2)
    discounts = np.array([0.729, 0.0, 0.81, 0.9], dtype=np.float32)
    batch = Batch(rng.random((4, 6), dtype=np.float32), np.array([0, 1, 2, 1]), rng.random(4, dtype=np.float32),
                  rng.random((4, 6), dtype=np.float32), np.array([0, 1, 0, 0], dtype=np.float32), discounts)
    with torch.no_grad():
        q_sa = q(torch.from_numpy(batch.states)).numpy()[np.arange(4), batch.actions]
        value = target(torch.from_numpy(batch.next_states)).numpy().max(axis=1)
    d = q_sa - (batch.rewards + discounts * value)
    huber = np.where(np.abs(d) <= 1.0, 0.5 * d * d, np.abs(d) - 0.5).mean()
    assert td_loss(q, target, batch, 0.9, 1.0).item() == pytest.approx(huber, rel=1e-5)


def test_resume_drops_the_log_rows_after_the_checkpoint(tmp_path):
    from training.train import truncate_log

    log = tmp_path / "progress.csv"
    log.write_text("step,episode\n1000,0\n2000,1\n3000,2\n")
    assert truncate_log(log, 2000) == 1
    assert log.read_text().splitlines() == ["step,episode", "1000,0", "2000,1"]
    assert truncate_log(log, 2000) == 0
