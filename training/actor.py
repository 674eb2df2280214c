"""The pipelined training loop (`TrainConfig.loop = "pipelined"`, issue 17): acting and learning overlap.

In the sync loop (training/train.py) the learner waits for every env step and the env for every
update: one core idles whenever the other's half of a step is longer. Here the env's worker
process also acts: it is sent the network's weights and runs a chunk of `pipeline_chunk` steps
with them (the robot's perception, ε-greedy, the turn commitment and the reward, training/acting.py,
with a numpy forward pass), while the learner makes that chunk's updates on the replay as it
stood before the chunk. Then the chunk's transitions join the replay, the learner's new weights
go out with the next chunk, and so on. Neither waits for the other within a chunk.

What changes against the sync loop, and what does not (docs/training.md, Throughput):

- unchanged: one update per `train_every` env steps from `learning_starts` on (the update
  ratio), the target network's hard copy every `target_update_every` steps, the ε schedule by env
  step, the replay and the batch;
- the actor acts with weights up to `pipeline_chunk` updates old (the sync loop's are one update
  old), and an update draws from transitions up to `pipeline_chunk` steps older than the sync
  loop's would. With the default 50 steps (10 s of robot time) against a 10,000-step replay and a
  1,000-step target period, both lags are small;
- the periodic evaluation runs in a process of its own beside training (training/eval_worker.py),
  on a copy of the weights at its step, where the sync loop stops for it;
- the actor's ε-greedy draws and odometry drift seeds come from its own generator (seeded from
  the run's seed, kept in the checkpoint), the learner's batches from the trainer's: a seed gives
  the same weights run after run in this mode, other weights than the sync loop's.

Chunks are in lockstep, so the run is deterministic whatever the two processes' speeds.
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import numpy as np

from controller.learning.replay import FrameReplay
from training.acting import Acting, env_config, numpy_q
from training.checkpoint import restore_rng, rng_state
from training.config import TrainConfig
from training.eval_worker import BackgroundEval
from training.run_log import TrainResult, loop_session, progress_postfix, worker_context, worker_signals

if TYPE_CHECKING:
    import csv
    from multiprocessing.connection import Connection

ACTOR_STREAM = 1          # the actor's generator: SeedSequence([seed, ACTOR_STREAM])
POLL_S = 1.0              # how often a learner waiting for a chunk checks the actor is alive
CLOSE_S = 10.0            # how long the actor gets to exit before it is terminated


def layer_sizes(config: TrainConfig) -> tuple[int, ...]:
    """The network's widths, input to output (training/dqn.py's QNetwork for this config)."""
    return (config.controller_config().expected_contract().width, *config.hidden, 3)


def weight_views(buffer: Any, sizes: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """[out, in] weights and [out] biases per layer, as views of one shared float32 buffer."""
    flat = np.frombuffer(buffer, dtype=np.float32)
    views, at = [], 0
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=False):
        w = flat[at:at + fan_in * fan_out].reshape(fan_out, fan_in)
        at += fan_in * fan_out
        b = flat[at:at + fan_out]
        at += fan_out
        views.append((w, b))
    return views


def actor_main(conn: Connection, config_json: str, step: int, saved_rng: dict | None, buffer: Any,
               learner_end: Connection | None = None) -> None:
    """The worker: an env, the acting pipeline and a generator; runs chunks until told to close,
    each with the weights the learner left in the shared `buffer` before sending it, or until
    the learner is gone: `learner_end`, the pipe's other end that a forked worker inherits, is
    closed first, so the learner's death (SIGKILL, the OOM killer) is an EOF here, not a
    worker blocked in recv for ever."""
    from hil_sim.world.env import ExplorationEnv

    if learner_end is not None:
        learner_end.close()
    worker_signals()   # a terminal's Ctrl-C, a group's SIGTERM: the learner's to act on
    config = TrainConfig.from_json(config_json)
    weights = weight_views(buffer, layer_sizes(config))
    acting = Acting(config)
    rng = restore_rng(saved_rng) if saved_rng is not None else np.random.default_rng([config.seed, ACTOR_STREAM])
    env = ExplorationEnv(env_config(config))
    try:
        obs, info = env.reset(seed=config.seed + step)
        events: list[tuple] = [("start", *acting.start_episode(obs, info["pose"], rng))]
        episode_reward, episode_length = 0.0, 0
        while True:
            try:
                message = conn.recv()
            except EOFError:   # the learner died without a word
                return
            if message[0] == "close":
                return
            _, n = message
            episodes: list[dict[str, float]] = []
            for _ in range(n):
                epsilon = acting.schedule.value(step)
                action = acting.choose(numpy_q(weights, acting.state), step, rng)
                obs, reward, terminated, truncated, info = env.step(action)
                step += 1
                frame, r, place = acting.observe(obs, info["pose"], float(reward), bool(info["in_contact"]))
                events.append(("add", action, r, frame, bool(terminated), place))
                episode_reward += r
                episode_length += 1
                if terminated or truncated:
                    episodes.append({"step": step, "episode_reward": episode_reward, "episode_length": episode_length,
                                     "epsilon": epsilon, "coverage": float(info["coverage"]),
                                     "collisions": int(info["collisions"])})
                    episode_reward, episode_length = 0.0, 0
                    obs, info = env.reset()
                    events.append(("start", *acting.start_episode(obs, info["pose"], rng)))
            try:
                conn.send((events, episodes, rng_state(rng)))
            except (BrokenPipeError, OSError):   # the learner died as this chunk ran
                return
            events = []
    finally:
        env.close()


class ActorProcess:
    """The learner's end of the actor: start, send a chunk, wait for it, close."""

    def __init__(self, config: TrainConfig, step: int, saved_rng: dict | None) -> None:
        context = worker_context()   # the child never calls torch
        sizes = layer_sizes(config)
        # The weights go through shared memory, not the pipe: pickling 1.3 MB a chunk cost 6 ms.
        # The learner writes them only between a chunk's end and the next one's start.
        buffer = context.RawArray("f", sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:], strict=False)))
        self._weights = weight_views(buffer, sizes)
        self._conn, child = context.Pipe()
        self._process = context.Process(target=actor_main,
                                        args=(child, config.to_json(), step, saved_rng, buffer, self._conn),
                                        name="mmqn-actor", daemon=True)
        self._process.start()
        child.close()

    def send(self, weights: list[tuple[np.ndarray, np.ndarray]], n: int) -> None:
        """Run the next `n` steps acting with `weights`."""
        for (w, b), (w_new, b_new) in zip(self._weights, weights, strict=True):
            np.copyto(w, w_new)
            np.copyto(b, b_new)
        self._conn.send(("run", n))

    def receive(self) -> tuple[list[tuple], list[dict[str, float]], dict]:
        try:
            while not self._conn.poll(POLL_S):
                if not self._process.is_alive():
                    break
            else:
                return self._conn.recv()
        except (EOFError, OSError):
            pass
        self._process.join(CLOSE_S)
        raise RuntimeError(f"the training actor process exited (code {self._process.exitcode}) in the middle "
                           "of a chunk; the last checkpoint resumes the run")

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(BrokenPipeError, OSError):   # it died: kill() below
                self._conn.send(("close",))
            self._process.join(CLOSE_S)
        if self._process.is_alive():   # SIGKILL: it outlives a SIGTERM by TERM_GRACE_S (worker_signals)
            self._process.kill()
            self._process.join(CLOSE_S)
        self._conn.close()


class Learner(Protocol):
    """What the pipelined loop needs of the learner (training/train.py's Trainer)."""
    config: TrainConfig
    run_dir: Path
    step: int
    episode: int
    replay: FrameReplay
    acting: Acting
    actor_rng: dict | None

    def weights(self) -> list[tuple[np.ndarray, np.ndarray]]: ...
    def updates(self, m: int) -> float: ...
    def sync_target(self) -> None: ...
    def save(self) -> None: ...
    def open_log(self) -> tuple[csv.DictWriter, TextIO]: ...


def run_pipelined(trainer: Learner, progress: bool) -> TrainResult:
    cfg = trainer.config
    t0, start_step, interrupted = time.perf_counter(), trainer.step, False
    loss, last_reward = math.nan, math.nan
    evals = BackgroundEval(cfg, trainer.run_dir / "eval.csv")   # training/eval_worker.py
    with loop_session(lambda: ActorProcess(cfg, trainer.step, trainer.actor_rng), trainer.open_log,
                      cfg.total_steps, trainer.step, progress) as (actor, out):
        try:
            while trainer.step < cfg.total_steps and not out.stop.requested:
                n = min(cfg.pipeline_chunk, cfg.total_steps - trainer.step)
                actor.send(trainer.weights(), n)
                loss = _chunk_updates(trainer, n, loss)
                events, episodes, trainer.actor_rng = actor.receive()
                _store(trainer, events)
                before, trainer.step = trainer.step, trainer.step + n
                for row in episodes:
                    out.writer.writerow({**row, "episode": trainer.episode, "loss": loss,
                                         "steps_per_s": (row["step"] - start_step) / (time.perf_counter() - t0)})
                    trainer.episode += 1
                    last_reward = row["episode_reward"]
                if episodes:
                    out.log.flush()
                out.bar.update(n)
                if _crossed(before, trainer.step, cfg.log_every):
                    epsilon = trainer.acting.schedule.value(trainer.step)
                    out.bar.set_postfix(progress_postfix(last_reward, loss, epsilon))
                if cfg.eval_every and _crossed(before, trainer.step, cfg.eval_every):
                    evals.start(trainer.step, trainer.weights())
                if _crossed(before, trainer.step, cfg.checkpoint_every):
                    trainer.save()
        except KeyboardInterrupt:   # a second Ctrl-C
            interrupted = True
    trainer.save()
    evals.wait()
    interrupted = interrupted or out.stop.requested
    return TrainResult(trainer.step, time.perf_counter() - t0, trainer.run_dir, interrupted, start_step)


def _chunk_updates(trainer: Learner, n: int, loss: float) -> float:
    """The updates of the `n` steps from trainer.step, where the sync loop makes them: one per
    train_every steps from learning_starts on, in runs between target copies (a copy falls after
    step s when (s + 1) is a multiple of target_update_every). The last loss, `loss` if none."""
    cfg = trainer.config
    pending = 0
    for k in range(n):
        s = trainer.step + k
        if s >= cfg.learning_starts and s % cfg.train_every == 0:
            pending += 1
        if (s + 1) % cfg.target_update_every == 0:
            if pending:
                loss, pending = trainer.updates(pending), 0
            trainer.sync_target()
    return trainer.updates(pending) if pending else loss


def _store(trainer: Learner, events: list[tuple[Any, ...]]) -> None:
    for event in events:
        if event[0] == "start":
            trainer.replay.start_episode(event[1], event[2])
        else:
            _, action, reward, frame, terminated, place = event
            trainer.replay.add(action, reward, frame, terminated, place)


def _crossed(before: int, after: int, every: int) -> bool:
    """A multiple of `every` lies in (before, after]."""
    return after // every > before // every
