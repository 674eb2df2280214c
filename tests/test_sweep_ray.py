"""`mmqn sweep --backend ray` (training/sweep_ray.py) on a local Ray of two CPUs: the same runs
as the local backend for the same seeds, and a sweep whose worker is killed mid-trial still
finishing every trial, the killed one resumed from its checkpoint, a failing one reported
without losing the others, and never more trials at once than their CPUs. A bad --address is
one line. About a minute and a quarter here (three local Rays started and stopped, four
300-step runs and a retry)."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from controller.errors import UserInputError  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.sweep import run_sweep, summarise  # noqa: E402
from training.sweep_coverage import COVERAGE_FILE, CoverageSpec  # noqa: E402
from training.sweep_ray import parse_address, run_sweep_ray  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = TrainConfig(total_steps=300, learning_starts=64, batch_size=32, replay_size=500, hidden=(16, 8),
                   eval_every=0, checkpoint_every=100, max_episode_steps=100, families=("rooms",))
KILL_AT = 200   # the scripted trial's worker dies right after its checkpoint at this step


def progress_rows(run: Path) -> list[dict]:
    """progress.csv without its steps_per_s, the one column that is the machine's, not the run's."""
    with open(run / "progress.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k != "steps_per_s"} for row in csv.DictReader(fh)]


def arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def scripted_train(config: TrainConfig, run: Path, resume: bool = False, progress: bool = True):
    """training.train.train as the killed-worker test's tasks call it (pickled by reference: the
    workers import this module from the driver's working directory). Each attempt is logged in
    the run's attempts.txt. Seed 1: the first attempt's worker SIGKILLs itself after the
    checkpoint at KILL_AT, mid-trial (its env worker still running). Seed 2: fails in training."""
    from training.train import Trainer, train

    with open(run.parent / f"{run.name}.attempts", "a") as fh:
        fh.write(f"resume={resume}\n")
    if config.seed == 2:
        raise ValueError("boom: this trial cannot train")
    if config.seed == 1 and not (run.parent / f"{run.name}.killed").exists():
        save = Trainer.save

        def save_then_die(self) -> None:
            save(self)
            if self.step >= KILL_AT:
                (run.parent / f"{run.name}.killed").write_text(f"{self.step}\n")
                os.kill(os.getpid(), signal.SIGKILL)

        Trainer.save = save_then_die   # this worker dies with it
    return train(config, run, resume=resume, progress=progress)


def test_the_ray_backend_trains_the_same_runs_as_the_local_one(tmp_path):
    local, remote = tmp_path / "local", tmp_path / "ray"
    spec = CoverageSpec(episodes=1, steps=20)
    run_sweep(TINY, [0, 3], [0], local, progress=False, coverage=spec)
    said: list[str] = []
    outcome = run_sweep_ray(TINY, [0, 3], [0], remote, num_cpus=2, say=said.append, coverage=spec)
    assert outcome.ok and sorted(outcome.done) == ["m0_s0", "m3_s0"], said
    assert not ray.is_initialized(), "the sweep's own local Ray is shut down"
    assert said[-1] == "trials: 2 done, 0 running, 0 failed, 0 pending", said
    assert sum("; validation coverage " in line for line in said) == 2, said
    for name in ("m0_s0", "m3_s0"):
        rows = progress_rows(local / name)
        assert rows and progress_rows(remote / name) == rows, name
        a, b = arrays(local / name / "checkpoint" / "weights.npz"), arrays(remote / name / "checkpoint" / "weights.npz")
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), name
        assert json.loads((remote / name / "checkpoint" / "state.json").read_text())["step"] == TINY.total_steps
        assert (remote / name / COVERAGE_FILE).read_text() == (local / name / COVERAGE_FILE).read_text(), name
    with warnings.catch_warnings():   # bins no episode of these short runs ends in are NaN, and say so
        warnings.simplefilter("ignore", RuntimeWarning)
        figure = [json.dumps(summarise(o, [0, 3], [0], TINY.total_steps)) for o in (local, remote)]
    assert figure[0] == figure[1]   # (as JSON: NaN equals NaN there)
    # A second sweep finds every trial finished: nothing runs, Ray is not even started.
    again: list[str] = []
    assert run_sweep_ray(TINY, [0, 3], [0], remote, num_cpus=2, say=again.append,
                         coverage=spec).done == ["m0_s0", "m3_s0"]
    assert again == [] and not ray.is_initialized()


def test_a_killed_worker_is_retried_and_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "sweep"
    said: list[str] = []
    outcome = run_sweep_ray(TINY, [0], [1, 2], out, num_cpus=2, say=said.append, train_fn=scripted_train)
    log = "\n".join(said)
    # the failing trial: one line with its error, after no retry (an exception in training is not retried)
    assert outcome.failed == {"m0_s2": "ValueError: boom: this trial cannot train"}, log
    assert "m0_s2: failed: ValueError: boom: this trial cannot train" in said, log
    assert (out / "m0_s2.attempts").read_text() == "resume=False\n"
    # the other finished, on its second attempt, from the checkpoint its killed worker left at KILL_AT
    assert outcome.done == ["m0_s1"], log
    assert (out / "m0_s1.killed").read_text() == f"{KILL_AT}\n"
    assert (out / "m0_s1.attempts").read_text() == "resume=False\nresume=True\n"
    assert f"m0_s1: finished, {TINY.total_steps} steps" in log and f"resumed from step {KILL_AT}, attempt 2" in log
    assert json.loads((out / "m0_s1" / "checkpoint" / "state.json").read_text())["step"] == TINY.total_steps
    steps = [int(r["step"]) for r in progress_rows(out / "m0_s1")]
    assert steps == sorted(set(steps)) and steps[-1] <= TINY.total_steps   # no episode logged twice
    assert said[-1] == "trials: 1 done, 0 running, 1 failed, 0 pending", log


def timed_train(config: TrainConfig, run: Path, resume: bool = False, progress: bool = True):
    """A trial that holds its CPUs for a second and logs when (the test below): no training."""
    import time
    from types import SimpleNamespace

    start = time.monotonic()
    time.sleep(1.0)
    with open(run.parent / "intervals.txt", "a") as fh:
        fh.write(f"{start} {time.monotonic()}\n")
    return SimpleNamespace(steps=config.total_steps, started_at=0, seconds=1.0, interrupted=False)


@ray.remote(num_cpus=0, max_concurrency=8)
class SlowBoard:
    """The sweep's board, slow to answer (a board actor still starting, a busy head node), to
    many callers at once."""

    def __init__(self) -> None:
        self.attempts: dict[str, int] = {}

    def start(self, name: str) -> int:
        import time

        time.sleep(1.5)
        self.attempts[name] = self.attempts.get(name, 0) + 1
        return self.attempts[name]

    def snapshot(self) -> dict[str, int]:
        return dict(self.attempts)


def test_trials_never_run_more_at_once_than_their_cpus_allow(tmp_path, monkeypatch):
    # A pipelined trial takes two CPUs (learner and env worker): on two, one at a time. A task
    # blocked in ray.get lends its CPUs out: trials that waited on the board as they began ran
    # in pairs on this two-core machine, in the first full-length sweep.
    import training.sweep_ray as sweep_ray

    monkeypatch.setattr(sweep_ray, "_Board", SlowBoard)
    out = tmp_path / "sweep"
    config = replace(TINY, loop="pipelined", learning_starts=100)
    outcome = run_sweep_ray(config, [0], [0, 1, 2], out, num_cpus=2, train_fn=timed_train)
    assert outcome.ok and len(outcome.done) == 3, outcome
    spans = sorted(tuple(map(float, line.split())) for line in (out / "intervals.txt").read_text().splitlines())
    assert len(spans) == 3 and all(a[1] <= b[0] for a, b in zip(spans[:-1], spans[1:], strict=True)), spans


def mmqn(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mmqn_cli.main", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_sigterm_on_the_driver_stops_the_sweep_with_its_runs_saved(tmp_path):
    # `kill PID` of a sweep started in the background (where a script's `&` ignores SIGINT) or a
    # scheduler's stop: as a Ctrl-C, the tasks cancelled and the running trial saved. Ray's own
    # SIGTERM handler only died, leaving the run at its last periodic checkpoint.
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "mmqn_cli.main", "sweep", "--backend", "ray", "--memory", "0", "--seeds", "0",
           "--steps", "100000", "--coverage-episodes", "0", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    try:
        deadline = time.time() + 180
        while not (out / "m0_s0" / "progress.csv").exists() and time.time() < deadline:
            time.sleep(0.5)
        time.sleep(2.0)
        proc.terminate()     # the driver alone
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "interrupted: cancelling 1 trials" in stdout, stdout
    # the interrupt's checkpoint: the first periodic one comes at step 10,000, far beyond these seconds
    state = json.loads((out / "m0_s0" / "checkpoint" / "state.json").read_text())
    assert 0 < state["step"] < 10_000


def closed_port() -> int:
    with socket.socket() as s:   # a port nothing listens on once this socket is closed
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_one_line_before_any_work(tmp_path):
    port = closed_port()
    out = mmqn("sweep", "--backend", "ray", "--address", f"127.0.0.1:{port}", "--memory", "0", "--seeds", "0",
               "--steps", "2000", "--out", str(tmp_path / "s"))
    lines = [line for line in out.stderr.splitlines() if line.strip() and not line.startswith("pybullet build time")]
    assert out.returncode == 2 and "Traceback" not in out.stderr and len(lines) == 1, out.stderr
    assert lines[0].startswith(f"mmqn sweep: error: --address 127.0.0.1:{port}: no Ray head answers there"), lines[0]
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("address", ["head-without-port", "10.0.0.5:99999", ":6379", "head:port"])
def test_an_address_not_host_port_is_refused_naming_the_flag(address):
    with pytest.raises(UserInputError, match=rf"^--address {re.escape(address)}: expected the Ray head's HOST:PORT"):
        parse_address(address)
    assert parse_address("10.0.0.5:6379") == ("10.0.0.5", 6379) and parse_address("auto") is None
