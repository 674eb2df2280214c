"""`mmqn sweep --backend ray`: the sweep's trials as Ray tasks, on this machine or a cluster.

Each (memory size, seed) trial is one task (of one CPU, two with the pipelined loop) that calls
training.sweep.finish_trial, the local backend's own function: the same `train()` into the
same run directory, the finished trials skipped, an unfinished one resumed from its
checkpoint, then its coverage on validation maps where the sweep measures it. So a seed gives
the same run on either backend, and either backend resumes what the other left.

A worker that dies (killed, out of memory, its node lost) is a system failure: Ray runs the
task again, up to `max_retries` times, and the retry resumes from the run's last checkpoint
(run_trial decides resume when the attempt starts). An exception in training is not retried
(it would fail again): the trial is reported failed in one line and the others go on.

Ctrl-C (or SIGTERM) on the driver cancels every task: Ray raises the interrupt in each running task, where
train()'s SIGINT handler stops between two steps and saves a checkpoint, and the sweep waits
for those checkpoints (up to CANCEL_GRACE_S; a second Ctrl-C stops waiting) before it ends. A
task killed before it saved keeps its last periodic checkpoint. Either way the next sweep
resumes. Ray is imported here only: nothing else in the project imports it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import ray
from ray.exceptions import RayError, RayTaskError, TaskCancelledError, WorkerCrashedError

from controller.errors import UserInputError
from training.config import LoopMode, TrainConfig
from training.sweep import Trial, finish_trial, finished_line, sigterm_as_ctrl_c, sweep_trials, trial_done
from training.sweep_coverage import CoverageSpec, measured

MAX_RETRIES = 3          # a trial's worker may die this many times before the trial is failed
CANCEL_GRACE_S = 120.0   # after Ctrl-C, how long the running trials get to save their checkpoints
MARKER = ".ray-sweep"    # written by the driver in --out; each task checks it sees the same one


@dataclass
class SweepOutcome:
    """What a Ray sweep did: trial names by how they ended, and each failure's one line."""
    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


def parse_address(address: str) -> tuple[str, int] | None:
    """`--address` as (host, port), or None for "auto" (a cluster started on this machine)."""
    if address == "auto":
        return None
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserInputError(f"--address {address}: expected the Ray head's HOST:PORT (e.g. 10.0.0.5:6379, "
                             "the port of `ray start --head --port=6379`) or auto")
    return host.strip("[]"), int(port)


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """A TCP connection to the head before ray.init: no answer there is one line at once, not
    Ray's own retries for a minute and a traceback."""
    target = parse_address(address)
    if target is None:
        return
    try:
        socket.create_connection(target, timeout=timeout).close()
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise UserInputError(f"--address {address}: no Ray head answers there ({reason}); expected a running "
                             "cluster's HOST:PORT (`ray start --head --port=6379` on the head)") from None


def connect(address: str | None, num_cpus: int | None) -> bool:
    """Join the cluster at `address`, or start a local one of `num_cpus` CPUs (no dashboard;
    a new one even where RAY_ADDRESS or a `ray start` on this machine names another). Quiet:
    Ray's own logging at errors only, and the workers' output stays in Ray's session logs (a
    trial's error comes back as its exception). False if this process was already connected
    (a test's cluster): the caller then leaves it running."""
    if ray.is_initialized():
        return False
    if address is None:
        # Ray runs its workers at niceness 15: beside any other work they would all but stop.
        # The trials run at the driver's niceness instead, as the local backend's do.
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 logging_level=logging.ERROR, log_to_driver=False, _system_config={"worker_niceness": 0})
        return True
    check_reachable(address)
    with tempfile.TemporaryFile("w+") as said:
        try:
            with _stderr_to(said):   # Ray's core logs each failed try to join (a minute of them) there
                ray.init(address=address, logging_level=logging.ERROR, log_to_driver=False)
        except (ConnectionError, RuntimeError) as error:
            said.seek(0)
            hint = ("; the cluster asks for Ray's token authentication: set RAY_AUTH_MODE=token and its token "
                    "(RAY_AUTH_TOKEN, or ~/.ray/auth_token) here as on its nodes"
                    if "InvalidAuthToken" in said.read() else "")
            raise UserInputError(f"--address {address}: could not join a Ray cluster there ({error}){hint}") from None
    return True


@contextlib.contextmanager
def _stderr_to(file) -> Iterator[None]:
    """File descriptor 2 (where Ray's C++ core writes) into `file` for the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        os.dup2(file.fileno(), 2)
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


@ray.remote(num_cpus=0)
class _Board:
    """Which trials have started an attempt, and how many: the driver's "running" count (a
    task queued for a free CPU has not called in yet) and its retries."""

    def __init__(self) -> None:
        self.attempts: dict[str, int] = {}

    def start(self, name: str) -> int:
        self.attempts[name] = self.attempts.get(name, 0) + 1
        return self.attempts[name]

    def snapshot(self) -> dict[str, int]:
        return dict(self.attempts)


@ray.remote(num_cpus=1)
def _trial_task(trial: Trial, marker: str, board, train_fn: Callable | None, coverage: CoverageSpec | None) -> dict:
    """One trial on a Ray worker: the sweep directory must be the driver's (shared storage),
    then finish_trial, which skips a finished run, resumes one with a checkpoint and measures its
    coverage where the sweep does (training/sweep_coverage.py). The board's
    answer is read only once the trial has trained: a task blocked in ray.get lends its CPUs
    back to the scheduler, which would start another trial on them beside this one."""
    attempt_ref = board.start.remote(trial.name)
    seen = trial.run.parent / MARKER
    if not seen.is_file() or seen.read_text().strip() != marker:
        raise RuntimeError(f"{trial.run.parent} on node {socket.gethostname()} is not the driver's --out: "
                           "it must be on storage every node mounts at the same path")
    result = finish_trial(trial, coverage, progress=False, train_fn=train_fn)
    try:
        attempt = int(ray.get(attempt_ref, timeout=60))
    except RayError:   # the board only counts: a trial runs without it
        attempt = 0
    figures = measured(trial.run, coverage) if coverage is not None else None
    said = {"attempt": attempt, "coverage": None if figures is None else figures["coverage"]}
    if result is None:   # finished before: by an attempt lost before it could say so, or by a sweep without coverage
        return {"steps": trial.config.total_steps, "started_at": trial.config.total_steps, "seconds": 0.0,
                "interrupted": False, **said}
    return {"steps": result.steps, "started_at": result.started_at, "seconds": result.seconds,
            "interrupted": result.interrupted, **said}


def failure_line(error: BaseException, retries: int = MAX_RETRIES) -> str:
    """A failed task's error in one line: the exception in training (its last line), or what
    became of the worker."""
    if isinstance(error, RayTaskError):
        cause = error.cause
        if cause is not None and not isinstance(cause, RayError):
            text = str(cause).strip().splitlines()
            return f"{type(cause).__name__}: {text[-1] if text else ''}".rstrip(": ")
    if isinstance(error, WorkerCrashedError):
        return f"its worker died {retries + 1} times (killed, out of memory, or its node was lost)"
    if isinstance(error, TaskCancelledError):
        return "cancelled"
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


def cpus_per_trial(config: TrainConfig) -> int:
    """What Ray reserves for one trial: the pipelined loop keeps its learner and its acting env
    worker busy at once (docs/training.md, Throughput), the sync loop about one core's worth."""
    return 2 if config.loop_mode is LoopMode.PIPELINED else 1


def run_sweep_ray(base: TrainConfig, memories: list[int], seeds: list[int], out: Path, *,
                  address: str | None = None, num_cpus: int | None = None, progress: bool = True,
                  max_retries: int = MAX_RETRIES, train_fn: Callable | None = None,
                  say: Callable[[str], None] = print, poll_s: float = 2.0,
                  coverage: CoverageSpec | None = None) -> SweepOutcome:
    """Every unfinished trial (or, with `coverage`, unmeasured) as a Ray task; returns when all
    have ended. `train_fn` stands in for training.train.train (a test's, pickled to the
    workers). Progress lines (`trials: 3 done, 2 running, 0 failed, 1 pending`) as the counts
    change; a trial's end, and a failure with its error, in one line each, whatever `progress`."""
    out = Path(out).absolute()   # a worker's working directory is not the driver's
    trials = sweep_trials(base, memories, seeds, out)
    outcome = SweepOutcome(done=[t.name for t in trials if trial_done(t, coverage)])
    todo = [t for t in trials if t.name not in outcome.done]
    if not todo:
        return outcome
    owned = connect(address, num_cpus)
    refs: dict = {}
    try:   # SIGTERM as Ctrl-C from here: ray.init installs a SIGTERM handler of its own, which only dies
        with sigterm_as_ctrl_c():
            try:
                out.mkdir(parents=True, exist_ok=True)
                marker = uuid.uuid4().hex
                (out / MARKER).write_text(marker + "\n")
                board = _Board.remote()
                for t in todo:
                    ref = _trial_task.options(name=f"mmqn-sweep-{t.name}", num_cpus=cpus_per_trial(t.config),
                                              max_retries=max_retries, retry_exceptions=False)
                    refs[ref.remote(t, marker, board, train_fn, coverage)] = t
                _wait(refs, board, outcome, len(trials), progress, say, poll_s, max_retries)
            except KeyboardInterrupt:
                _cancel(refs, say)
                raise
    finally:
        if owned:
            ray.shutdown()
    return outcome


def _wait(refs: dict, board, outcome: SweepOutcome, total: int, progress: bool, say: Callable[[str], None],
          poll_s: float, retries: int) -> None:
    shown, attempts = None, {}   # type: tuple | None, dict[str, int]
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=poll_s)
        for ref in ready:
            trial = refs.pop(ref)
            try:
                result = ray.get(ref)
            except RayError as error:
                outcome.failed[trial.name] = failure_line(error, retries)
                say(f"{trial.name}: failed: {outcome.failed[trial.name]}")
                continue
            if result["interrupted"]:   # stopped from outside the sweep (a SIGINT to the worker)
                outcome.failed[trial.name] = f"interrupted at step {result['steps']} (resumable)"
                say(f"{trial.name}: failed: {outcome.failed[trial.name]}")
            else:
                outcome.done.append(trial.name)
                say(finished_line(trial.name, result))
        try:
            now = ray.get(board.snapshot.remote(), timeout=30)
        except RayError:   # the board is only for the counts: without it, every queued trial is "pending"
            now = {}
        for name, count in now.items():
            if count > attempts.get(name, 1) and any(t.name == name for t in refs.values()):
                say(f"{name}: its worker was lost; attempt {count} resumes from its last checkpoint")
        attempts = now
        running = sum(1 for t in refs.values() if t.name in now)
        counts = (len(outcome.done), running, len(outcome.failed), total - len(outcome.done) - len(outcome.failed)
                  - running)
        if progress and counts != shown:
            say("trials: {} done, {} running, {} failed, {} pending".format(*counts))
            shown = counts


def _cancel(refs: dict, say: Callable[[str], None]) -> None:
    """Cancel every task still there and give the running ones CANCEL_GRACE_S to save their
    checkpoints (train() stops at its SIGINT); a second Ctrl-C stops the wait."""
    say(f"interrupted: cancelling {len(refs)} trials; the running ones save a checkpoint "
        "(Ctrl-C again to stop waiting)")
    for ref in refs:
        ray.cancel(ref, force=False)
    deadline = time.monotonic() + CANCEL_GRACE_S
    try:
        pending = list(refs)
        while pending and time.monotonic() < deadline:
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=1.0)
    except KeyboardInterrupt:
        pass
