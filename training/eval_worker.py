"""The pipelined loop's periodic evaluation, in a process of its own (issue 17).

The sync loop evaluates in the learner (training/train.py, `Trainer.evaluate`) and nothing
trains meanwhile. In the pipelined loop that stop was the largest cost left: four evaluations of
4,000 steps each, about 13% of a 100,000-step run on this 2-core machine. Here the learner hands
a copy of the weights at the evaluation's step to a forked process and trains on. The process
runs at a lower priority (`EVAL_NICE`), so it takes the time the actor idles while the learner
updates (the learner bounds the loop, docs/training.md) rather than the learner's, and it appends
its rows to eval.csv when done.

Its figures are those the learner would log at that step: the same weights, the same greedy
policy (the numpy forward pass the actor uses, training/acting.py), maps and seeds. One runs at a
time: the next waits for the last. At the run's end, a Ctrl-C or a SIGTERM, the loop waits for
the one running, up to `JOIN_S`, so that eval.csv has every row; past that it is stopped, and
the step it lacks is said in one line. A forked process holds copies of the learner's open
files, its pipe to the actor among them: if the learner is killed outright, the actor sees the
pipe close only when the evaluation running (seconds, on the freed cores) has ended too.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.config import TrainConfig
from training.evaluate import evaluate_policy, numpy_policy
from training.run_log import append_eval_rows, worker_context, worker_signals

EVAL_NICE = 10   # CFS gives a nice-10 process about a tenth of a nice-0 one's share of a busy core
JOIN_S = 300.0   # the most the loop waits at its end for an evaluation still running


def eval_main(config_json: str, step: int, weights: list[tuple[np.ndarray, np.ndarray]], path: str) -> None:
    """The process: evaluate `weights` as `config` says and append the rows, as of `step`."""
    worker_signals()   # Ctrl-C and a group's SIGTERM are the learner's to act on
    os.nice(EVAL_NICE)
    config = TrainConfig.from_json(config_json)
    rows = evaluate_policy(numpy_policy(weights), config, config.eval_episodes, config.eval_steps)
    append_eval_rows(Path(path), step, rows)


class BackgroundEval:
    """The learner's end: start an evaluation, wait for the one running."""

    def __init__(self, config: TrainConfig, path: Path, say: Callable[[str], None] = print) -> None:
        self._config_json = config.to_json()
        self._path = path
        self._say = say
        self._context = worker_context()
        self._running: tuple[int, multiprocessing.process.BaseProcess] | None = None

    def start(self, step: int, weights: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Evaluate `weights` (copies the caller will not change) as of `step`, after the last one."""
        self.wait()
        process = self._context.Process(target=eval_main, args=(self._config_json, step, weights, str(self._path)),
                                        name="mmqn-eval", daemon=True)
        process.start()
        self._running = (step, process)

    def wait(self, timeout_s: float = JOIN_S) -> None:
        """Let the evaluation running finish (up to `timeout_s`; then it is stopped) and say if it failed."""
        if self._running is None:
            return
        step, process = self._running
        self._running = None
        process.join(timeout_s)
        if process.is_alive():
            process.kill()
            process.join()
            self._say(f"the evaluation at step {step} did not finish in {timeout_s:.0f} s and was stopped; "
                      f"{self._path} has no rows for that step")
        elif process.exitcode != 0:
            self._say(f"the evaluation at step {step} failed (exit code {process.exitcode}, its error above); "
                      f"{self._path} has no rows for that step")
