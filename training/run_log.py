"""What both training loops share (training/train.py's sync loop, training/actor.py's pipelined
one): the progress log and its resume, the progress bar's figures, Ctrl-C (or SIGTERM) between
two steps, the signals of the processes a loop starts, what a loop holds open while it runs
(`loop_session`), and the result of a call."""

from __future__ import annotations

import contextlib
import csv
import io
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TextIO, TypeVar

import numpy as np

PROGRESS_FIELDS = ("step", "episode", "episode_reward", "episode_length", "epsilon", "loss", "coverage",
                   "collisions", "steps_per_s")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
TERM_GRACE_S = 60   # a worker sent SIGTERM (its whole group was) ends this long after, if not closed first


@dataclass
class TrainResult:
    steps: int            # the run's step count at the end
    seconds: float        # wall time of this call
    run_dir: Path
    interrupted: bool
    started_at: int = 0   # the step this call began from (a resume's checkpoint)

    @property
    def rate(self) -> float:
        """Steps per second of this call (a resume's earlier steps are not in `seconds`)."""
        return (self.steps - self.started_at) / max(self.seconds, 1e-9)


def worker_context() -> multiprocessing.context.BaseContext:
    """How a loop starts its processes (the actor, the evaluation): fork where there is one, as
    gymnasium's AsyncVectorEnv does for the sync loop (no re-import of the caller's __main__, so a
    script without a main guard works), spawn elsewhere."""
    return multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")


def append_eval_rows(path: Path, step: int, rows: list[dict[str, Any]]) -> None:
    """An evaluation's rows, each with its step, at the end of eval.csv (its header first if new),
    in one write."""
    if not rows:
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=("step", *rows[0].keys()))
    if not path.exists():
        writer.writeheader()
    for row in rows:
        writer.writerow({"step": step, **row})
    with open(path, "a", newline="") as fh:
        fh.write(text.getvalue())


def truncate_log(path: Path, step: int) -> int:
    """Drop the rows logged after `step`, the checkpoint a resume starts from: a run killed
    between two checkpoints logged episodes that the resumed run will log again. Atomic
    (temp file + rename); returns the number of rows dropped."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return 0
    header, body = rows[0], rows[1:]
    column = header.index("step")
    kept = [r for r in body if r and int(r[column]) <= step]
    if len(kept) == len(body):
        return 0
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows([header, *kept])
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return len(body) - len(kept)


def progress_postfix(last_reward: float, loss: float, epsilon: float) -> dict[str, str]:
    """The progress bar's figures; "–" for one that does not exist yet (no episode ended, no
    update before learning_starts) instead of a "nan" a user reads as a diverged network."""
    def text(value: float, digits: int) -> str:
        return f"{value:.{digits}f}" if np.isfinite(value) else "–"
    return {"episode_reward": text(last_reward, 1), "loss": text(loss, 3), "eps": text(epsilon, 2)}


class StopRequest:
    """Ctrl-C (SIGINT) or SIGTERM (`kill`, a scheduler's or systemd's stop) ends the loop between
    two steps instead of raising wherever it lands: a KeyboardInterrupt inside the vector env's
    pipe read or a torch call can leave the env worker half-way through a message, and closing
    it then hangs. The run saves its checkpoint as it stops. A second signal raises
    KeyboardInterrupt, for a user who does not want to wait for the checkpoint. Both are taken
    even where the program started with them ignored (a non-interactive shell's `cmd &` ignores
    SIGINT): `kill -INT` then stops the run as a Ctrl-C would."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    @classmethod
    def install(cls) -> StopRequest:
        stop = cls()
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                stop._previous[signum] = signal.signal(signum, stop._handle)
        return stop

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}


def worker_signals() -> None:
    """In a process a loop starts (the env worker, the actor): a terminal's Ctrl-C or a SIGTERM
    reaches the whole process group, and only the learner may act on it (StopRequest), or the
    worker dies mid-step and the run ends without its checkpoint. So SIGINT is ignored, and a
    SIGTERM ends the worker only TERM_GRACE_S later (SIGALRM), by when the learner has saved and
    closed it; a worker whose learner is gone or stuck still ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)   # not a handler inherited from the parent (pytest-timeout's)
    signal.signal(signal.SIGTERM, _term_later)


def _term_later(signum, frame) -> None:
    signal.alarm(TERM_GRACE_S)   # SIGALRM's default action ends the process


class Closeable(Protocol):
    def close(self) -> None: ...


W = TypeVar("W", bound=Closeable)


@dataclass
class LoopOutputs:
    """What a loop writes to as it runs: the progress log, the bar, and the Ctrl-C flag it polls."""
    writer: csv.DictWriter
    log: TextIO
    stop: StopRequest
    bar: Any                 # tqdm


@contextlib.contextmanager
def loop_session(start_worker: Callable[[], W], open_log: Callable[[], tuple[csv.DictWriter, TextIO]],
                 total: int, initial: int, progress: bool) -> Iterator[tuple[W, LoopOutputs]]:
    """A loop's env worker (started first: if it cannot start, nothing else is open), its
    progress log, Ctrl-C between two steps and its progress bar; on the way out, whatever
    happened, the bar closes, Ctrl-C is the terminal's again, the worker ends and the log closes."""
    from tqdm import tqdm

    with contextlib.ExitStack() as stack:
        worker = start_worker()
        stack.callback(worker.close)
        writer, log = open_log()
        stack.callback(log.close)
        stop = StopRequest.install()
        stack.callback(stop.restore)
        bar = tqdm(total=total, initial=initial, disable=not progress, unit="step", smoothing=0.05)
        stack.callback(bar.close)
        yield worker, LoopOutputs(writer, log, stop, bar)
