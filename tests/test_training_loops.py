"""The two training loops (issue 17): the pipelined one repeats itself for a seed, keeps the sync
loop's update ratio and target period, resumes, stops on Ctrl-C, says so when its actor dies,
and takes its actor with it when it is killed outright;
and `--device` falls back to the CPU in one line."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.process_helpers import alive, children, group_gone
from training.acting import numpy_q
from training.config import TrainConfig, TrainConfigError
from training.device import DeviceChoice, cuda_unavailable_reason, resolve
from training.dqn import QNetwork, adam_step, flushing_denormals
from training.export import load_run
from training.train import train

ROOT = Path(__file__).resolve().parents[1]
TINY = TrainConfig(total_steps=240, learning_starts=64, batch_size=32, replay_size=500, hidden=(16, 8),
                   eval_every=0, checkpoint_every=100, max_episode_steps=90, families=("rooms", "cluttered"),
                   target_update_every=50)
PIPELINED = replace(TINY, loop="pipelined", pipeline_chunk=20)


def weights(run: Path) -> list[np.ndarray]:
    return [w for layer in load_run(run)[1].numpy_weights() for w in layer]


def adam_steps(run: Path) -> set[int]:
    """The update count Adam kept for each parameter, from the checkpoint."""
    arrays = np.load(run / "checkpoint" / "optimizer.npz")
    return {int(arrays[k]) for k in arrays.files if k.endswith(".step")}


@pytest.fixture(scope="module")
def pipelined_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("pipelined") / "run"
    result = train(PIPELINED, run, progress=False)
    return run, result


def test_a_seed_gives_the_same_weights_in_the_pipelined_loop(pipelined_run, tmp_path):
    run, result = pipelined_run
    assert result.steps == PIPELINED.total_steps and not result.interrupted
    again = train(PIPELINED, tmp_path / "again", progress=False)
    assert again.steps == PIPELINED.total_steps
    for a, b in zip(weights(run), weights(tmp_path / "again"), strict=True):
        np.testing.assert_array_equal(a, b)
    sync = train(TINY, tmp_path / "sync", progress=False)   # another mode: other draws, other weights
    assert sync.steps == TINY.total_steps
    assert not all(np.array_equal(a, b) for a, b in zip(weights(run), weights(tmp_path / "sync"), strict=True))


def test_the_pipelined_loop_keeps_the_update_ratio_and_logs_every_episode(pipelined_run):
    run, _ = pipelined_run
    # one update per step from learning_starts on, as the sync loop makes
    assert adam_steps(run) == {PIPELINED.total_steps - PIPELINED.learning_starts}
    rows = (run / "progress.csv").read_text().splitlines()[1:]
    ends = [int(r.split(",")[0]) for r in rows]
    assert ends == [90, 180]   # 90-step episodes, logged at the step they ended
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    assert state["step"] == PIPELINED.total_steps and "actor_rng" in state


def test_the_sync_loop_makes_the_same_number_of_updates(tmp_path):
    train(TINY, tmp_path / "sync", progress=False)
    assert adam_steps(tmp_path / "sync") == {TINY.total_steps - TINY.learning_starts}


def test_a_pipelined_run_resumes_and_refuses_another_loop(pipelined_run, tmp_path):
    import shutil

    run, _ = pipelined_run
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    result = train(replace(PIPELINED, total_steps=300), copy, resume=True, progress=False)
    assert result.steps == 300 and result.started_at == 240
    assert adam_steps(copy) == {300 - PIPELINED.learning_starts}
    with pytest.raises(ValueError, match="another config"):
        train(replace(TINY, total_steps=300), copy, resume=True, progress=False)


def test_the_actors_numpy_forward_is_the_networks():
    torch.manual_seed(3)
    q = QNetwork(12, (7, 5))
    x = np.random.default_rng(3).random(12, dtype=np.float32)
    with torch.no_grad():
        expected = q(torch.from_numpy(x[None, :]))[0].numpy()
    np.testing.assert_allclose(numpy_q(q.numpy_weights(), x), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kwargs,needle", [
    ({"loop": "async"}, "loop"), ({"loop": "pipelined", "pipeline_chunk": 0}, "pipeline_chunk"),
    ({"loop": "pipelined", "learning_starts": 64, "pipeline_chunk": 50}, "learning_starts"),
])
def test_bad_loop_settings_are_refused_by_name(kwargs, needle):
    with pytest.raises(TrainConfigError, match=needle):
        TrainConfig(**kwargs)


def test_a_dead_actor_is_said_in_one_error(tmp_path):
    config = replace(PIPELINED, total_steps=100_000)
    killed: list[int] = []

    def kill_the_actor() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (tmp_path / "run" / "progress.csv").exists():
            time.sleep(0.2)
        time.sleep(1.0)
        for child in multiprocessing.active_children():
            if child.name == "mmqn-actor" and child.pid is not None:
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)

    killer = threading.Thread(target=kill_the_actor, daemon=True)
    killer.start()
    with pytest.raises(RuntimeError, match="actor process exited .* the last checkpoint resumes the run"):
        train(config, tmp_path / "run", progress=False)
    killer.join(10)
    assert killed


@pytest.mark.slow
def test_ctrl_c_stops_a_pipelined_run_with_a_checkpoint(tmp_path):
    # (SIGTERM takes the same path, StopRequest and worker_signals: the sync loop's test sends it.)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "mmqn_cli.main", "train", "--steps", "100000", "--learning-starts", "100",
           "--hidden", "16", "--eval-every", "0", "--loop", "pipelined", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    try:
        deadline = time.time() + 120
        while not (out / "progress.csv").exists() and time.time() < deadline:
            time.sleep(0.5)
        time.sleep(3.0)
        os.killpg(proc.pid, signal.SIGINT)   # the whole group, as a terminal's Ctrl-C: the actor too
        stdout, stderr = proc.communicate(timeout=120)
        assert group_gone(proc.pid, 10.0), "the actor outlived the run"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "resume with: mmqn train --out" in stdout
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["step"] > 0 and "actor_rng" in state


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc to find the actor")
def test_a_learner_killed_outright_takes_its_actor_with_it(tmp_path):
    # The OOM killer's SIGKILL leaves no time to close anything. A forked actor inherited the
    # learner's end of their pipe, so it never saw an EOF and waited in recv for ever, holding
    # its pybullet world and memory.
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "mmqn_cli.main", "train", "--steps", "100000", "--learning-starts", "100",
           "--hidden", "16", "--eval-every", "0", "--loop", "pipelined", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    try:
        deadline = time.time() + 120
        while not (out / "progress.csv").exists() and time.time() < deadline:
            time.sleep(0.5)
        actors = children(proc.pid)
        assert len(actors) == 1, actors
        proc.kill()          # the learner alone
        proc.wait(30)
        deadline = time.time() + 30
        while alive(actors[0]) and time.time() < deadline:
            time.sleep(0.2)
        assert not alive(actors[0]), "the actor outlived its learner"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_cuda_without_a_gpu_says_so_in_one_line_and_uses_the_cpu():
    reason = cuda_unavailable_reason()
    if reason is None:
        pytest.skip("this machine has CUDA: the fallback cannot be seen here")
    for choice in (DeviceChoice.CUDA, DeviceChoice.AUTO):
        device = resolve(choice)
        assert device.torch.type == "cpu" and "\n" not in device.note
        assert device.note.startswith(f"--device {choice.value}:") and "training on the CPU" in device.note
    assert resolve(DeviceChoice.CPU).note == ""


def test_train_device_cuda_trains_on_the_cpu_here(tmp_path):
    if cuda_unavailable_reason() is None:
        pytest.skip("this machine has CUDA")
    cmd = [sys.executable, "-m", "mmqn_cli.main", "train", "--steps", "120", "--learning-starts", "64",
           "--hidden", "8", "--eval-every", "0", "--max-episode-steps", "60", "--device", "cuda",
           "--no-progress", "--out", str(tmp_path / "run")]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("--device cuda:") and "training on the CPU" in lines[0]
    assert "sync loop, cpu" in done.stdout and "Traceback" not in done.stderr


def test_a_precomputed_target_maximum_gives_the_same_loss():
    from controller.learning.replay import Batch
    from training.dqn import best_next_values, td_loss

    torch.manual_seed(5)
    q, target = QNetwork(8, (6,)), QNetwork(8, (6,))
    rng = np.random.default_rng(5)
    batch = Batch(rng.random((64, 8), dtype=np.float32), rng.integers(0, 3, 64), rng.random(64, dtype=np.float32),
                  rng.random((64, 8), dtype=np.float32), (rng.random(64) < 0.1).astype(np.float32))
    best = best_next_values(target, batch.next_states)
    for part in (slice(0, 32), slice(32, 64)):
        piece = Batch(*(a[part] for a in batch[:5]))
        assert td_loss(q, target, piece, 0.9, 1.0, best_next=best[part]).item() == pytest.approx(
            td_loss(q, target, piece, 0.9, 1.0).item(), rel=1e-6)
    with pytest.raises(ValueError, match="double"):
        td_loss(q, target, piece, 0.9, 1.0, double=True, best_next=best[part])


@pytest.mark.parametrize("scale", [1e-3, 1.0, 100.0])
def test_clip_gradients_is_torchs_clip_bit_for_bit(scale):
    from training.dqn import clip_gradients

    torch.manual_seed(7)
    a, b = QNetwork(10, (8,)), QNetwork(10, (8,))
    b.load_state_dict(a.state_dict())
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        pa.grad = torch.randn_like(pa) * scale
        pb.grad = pa.grad.clone()
    torch.nn.utils.clip_grad_norm_(list(a.parameters()), 10.0)
    clip_gradients(list(b.parameters()), 10.0)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa.grad, pb.grad)


def test_a_loop_session_opens_nothing_when_its_worker_cannot_start_and_closes_all_on_an_error():
    """training/run_log.py's loop_session: the worker starts first, and whatever ends the body,
    the bar, the Ctrl-C handler, the worker and the log are closed (the handler restored)."""
    import csv
    import io

    from training.run_log import loop_session

    events: list[str] = []

    class Worker:
        def close(self) -> None:
            events.append("worker closed")

    class Log(io.StringIO):
        def close(self) -> None:
            events.append("log closed")

    def open_log():
        events.append("log opened")
        log = Log()
        return csv.DictWriter(log, fieldnames=["step"]), log

    def failing_start():
        raise RuntimeError("no env")

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(RuntimeError, match="no env"), loop_session(failing_start, open_log, 10, 0, False):
        pass
    assert events == [], "nothing may be opened before the worker is up"
    with pytest.raises(ValueError, match="mid-loop"), loop_session(Worker, open_log, 10, 0, False) as (_, out):
        assert signal.getsignal(signal.SIGINT) != before
        out.writer.writerow({"step": 1})
        raise ValueError("mid-loop")
    assert events == ["log opened", "log closed", "worker closed"]
    assert signal.getsignal(signal.SIGINT) == before


def test_the_pipelined_loop_evaluates_beside_training_as_the_learner_would(tmp_path):
    from training.evaluate import evaluate_greedy

    config = replace(PIPELINED, eval_every=120, eval_episodes=1, eval_steps=20)
    result = train(config, tmp_path / "run", progress=False)
    assert result.steps == config.total_steps
    # every evaluation's rows are in eval.csv when train() returns: the one at the last step too
    lines = (tmp_path / "run" / "eval.csv").read_text().splitlines()
    header, rows = lines[0].split(","), [dict(zip(lines[0].split(","), r.split(","), strict=True)) for r in lines[1:]]
    assert header[0] == "step" and [int(r["step"]) for r in rows] == [120, 120, 240, 240]
    # the figures at the last step are those of the learner's network evaluated in the learner
    expected = evaluate_greedy(load_run(tmp_path / "run")[1], config, config.eval_episodes, config.eval_steps)
    for row, want in zip(rows[2:], expected, strict=True):
        assert {k: row[k] for k in ("map_seed", "shield")} == {"map_seed": str(want["map_seed"]),
                                                                "shield": str(want["shield"])}
        for key in ("coverage", "collisions_per_1000", "reward", "vetoes"):
            assert float(row[key]) == pytest.approx(float(want[key]), rel=1e-6), key


def _sleep_long(*args) -> None:
    time.sleep(60)


def _fail(*args) -> None:
    raise RuntimeError("broken map")


@pytest.mark.parametrize(("target", "said"), [(_sleep_long, "did not finish in 1 s and was stopped"),
                                              (_fail, "failed (exit code 1")])
def test_an_evaluation_that_hangs_or_fails_is_said_and_training_goes_on(tmp_path, monkeypatch, target, said):
    import training.eval_worker as eval_worker

    monkeypatch.setattr(eval_worker, "eval_main", target)
    lines: list[str] = []
    evals = eval_worker.BackgroundEval(TINY, tmp_path / "eval.csv", say=lines.append)
    evals.start(120, [])
    evals.wait(timeout_s=1.0)
    assert len(lines) == 1 and said in lines[0] and "step 120" in lines[0] and "eval.csv" in lines[0]
    assert not (tmp_path / "eval.csv").exists()
    evals.wait()   # nothing running: nothing said
    assert len(lines) == 1


def _adam_stepped(fused_calls: bool, steps: int) -> tuple[QNetwork, torch.optim.Adam]:
    torch.manual_seed(11)
    net = QNetwork(12, (10, 6))
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3, fused=True, weight_decay=0.01)
    x = torch.randn(32, 12)
    for k in range(steps):
        optimizer.zero_grad(set_to_none=True)
        (net(x) ** 2).mean().mul(1 + 10 * (k % 2)).backward()
        if fused_calls:
            adam_step(optimizer)
        else:
            optimizer.step()
    return net, optimizer


def test_adam_step_is_the_optimizers_step_bit_for_bit():
    (a, oa), (b, ob) = _adam_stepped(False, 5), _adam_stepped(True, 5)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(oa.state[p][name], ob.state[q][name])


def test_adam_step_leaves_other_optimizers_to_their_own_step():
    net = QNetwork(6, (5,))
    optimizer = torch.optim.SGD(net.parameters(), lr=0.1)
    (net(torch.ones(2, 6)) ** 2).sum().backward()
    before = [p.detach().clone() for p in net.parameters()]
    adam_step(optimizer)
    assert all(not torch.equal(p, q) for p, q in zip(net.parameters(), before, strict=True))


def test_denormals_are_flushed_inside_the_updates_only():
    tiny = torch.tensor([1e-39, 1.0], dtype=torch.float32)   # 1e-39: below float32's smallest normal
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU has no flush-to-zero mode torch can set")
    with flushing_denormals():
        assert (tiny * 1.0).tolist() == [0.0, 1.0]
    assert (tiny * 1.0)[0].item() == pytest.approx(1e-39, rel=1e-3)
