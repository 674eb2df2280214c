"""`train(config, run_dir)`: DQN on the pybullet world through the robot's perception.

Two loops (`TrainConfig.loop`, docs/training.md): `sync`, here, where the env runs in a worker
process (gymnasium's AsyncVectorEnv) and steps while the learner updates, one step at a time;
and `pipelined` (training/actor.py), where the worker also acts and runs whole chunks of steps
while the learner updates on what came before. Each is seeded and reproducible for a given seed,
machine and device; a checkpoint (weights, optimizer, replay, RNG, counters) every
`checkpoint_every` steps and on Ctrl-C lets `resume=True` continue. The pybullet world itself
cannot be saved: a resumed run starts a fresh episode, seeded from the step it resumes at.
"""

from __future__ import annotations

import csv
import functools
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from controller.learning.replay import Batch, FrameReplay
from controller.state_keys import under_prefix, with_prefix
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.vector import vector_env
from training.acting import Acting, env_config
from training.actor import run_pipelined
from training.checkpoint import load_checkpoint, restore_rng, rng_state, save_checkpoint
from training.config import LoopMode, TrainConfig
from training.device import Device
from training.dqn import (
    QNetwork,
    dqn_update,
    flushing_denormals,
    load_optimizer_state_arrays,
    optimizer_state_arrays,
)
from training.evaluate import evaluate_greedy
from training.run_log import (
    PROGRESS_FIELDS,
    LoopOutputs,
    TrainResult,
    append_eval_rows,
    loop_session,
    progress_postfix,
    truncate_log,
    worker_signals,
)
from training.target_cache import TargetCache

__all__ = ["TrainResult", "Trainer", "env_config", "progress_postfix", "train", "truncate_log"]


def _make_env(config: TrainConfig):
    return functools.partial(_worker_env, env_config(config))


def _worker_env(config: EnvConfig) -> ExplorationEnv:
    """Runs in the env worker: the learner acts on Ctrl-C and SIGTERM (run_log.worker_signals)."""
    worker_signals()
    return ExplorationEnv(config)


class Trainer:
    def __init__(self, config: TrainConfig, run_dir: Path, device: Device | None = None) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.device = device if device is not None else Device.cpu()
        # One intra-op thread: the env worker has the other core, a 512-256 MLP at batch 32 gains
        # nothing from more, and on a busy machine torch's spinning OpenMP threads made an update
        # 25x slower (7 ms with one thread, 180 ms with two, measured beside two busy processes).
        torch.set_num_threads(1)
        self.controller = config.controller_config()
        width = self.controller.expected_contract().width
        place = config.place_input
        torch.manual_seed(config.seed)   # the weights are drawn on the CPU whatever the device: same start
        self.q = QNetwork(width, config.hidden).to(self.device.torch)
        self.target = QNetwork(width, config.hidden).to(self.device.torch)
        self.target.load_state_dict(self.q.state_dict())
        # fused: one pass over the parameters per step instead of one per operation; it was
        # 40% of an update at batch 32 on this 2-core machine (docs/training.md, Throughput)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=config.learning_rate, fused=True)
        self.replay = FrameReplay(config.replay_size, config.memory_frames, self.controller.perception.columns,
                                  0 if place is None else place.width)
        self.target_cache = TargetCache(config.replay_size)   # the pipelined loop's (updates())
        self.rng = np.random.default_rng(config.seed)
        self.step = 0
        self.episode = 0
        self.acting = Acting(config)   # the sync loop's; the pipelined loop's actor has its own
        self.actor_rng: dict | None = None   # the pipelined actor's generator state (training/actor.py)
        self.saved_state: dict = {}

    # -- checkpoint ---------------------------------------------------------------------

    def save(self) -> None:
        weights = with_prefix("q.", {k: v.detach().cpu().numpy() for k, v in self.q.state_dict().items()})
        weights.update(with_prefix("target.", {k: v.detach().cpu().numpy()
                                               for k, v in self.target.state_dict().items()}))
        state = {"step": self.step, "episode": self.episode, "rng": rng_state(self.rng),
                 "torch_rng": torch.get_rng_state().tolist(), "config": self.config.to_json(), **self.extra_state()}
        save_checkpoint(self.run_dir / "checkpoint", weights=weights,
                        optimizer=optimizer_state_arrays(self.optimizer), replay=self.replay.get_state(), state=state)

    def extra_state(self) -> dict:
        """What a loop keeps in the checkpoint beyond the learner's (the pipelined actor's RNG)."""
        return {} if self.actor_rng is None else {"actor_rng": self.actor_rng}

    def load(self) -> None:
        weights, optimizer, replay, state = load_checkpoint(self.run_dir / "checkpoint")
        saved = TrainConfig.from_json(state["config"])
        if replace(saved, total_steps=self.config.total_steps) != self.config:  # a resume may train longer
            raise ValueError(f"{self.run_dir}: the checkpoint was made with another config "
                             f"(hash {saved.hash[:12]}, this run {self.config.hash[:12]})")
        self.q.load_state_dict({k: torch.from_numpy(v) for k, v in under_prefix(weights, "q.").items()})
        self.target.load_state_dict({k: torch.from_numpy(v) for k, v in under_prefix(weights, "target.").items()})
        self.target_cache.clear()
        load_optimizer_state_arrays(self.optimizer, optimizer, self.device.torch)
        self.replay.set_state(replay)
        self.rng = restore_rng(state["rng"])
        torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
        self.step, self.episode = int(state["step"]), int(state["episode"])
        self.saved_state = state
        self.actor_rng = state.get("actor_rng")

    # -- the loop -----------------------------------------------------------------------

    def act(self) -> int:
        """The sync loop's action (training/acting.py): ε-greedy on the torch network, then the commitment."""
        with torch.no_grad():
            x = torch.from_numpy(self.acting.state[None, :]).to(self.device.torch)
            q = self.q(x)[0].cpu().numpy()
        return self.acting.choose(q, self.step, self.rng)

    def update(self) -> float:
        """One DQN update on a batch drawn from the replay; the loss."""
        cfg = self.config
        batch = self.replay.sample(cfg.batch_size, self.rng, cfg.n_step, cfg.gamma)
        with flushing_denormals():
            return dqn_update(self.q, self.target, self.optimizer, batch, cfg.gamma, cfg.huber_delta,
                              cfg.grad_clip, cfg.double_dqn, self.device.torch)

    def updates(self, m: int) -> float:
        """m DQN updates, their batches drawn at once from the replay and their target values
        computed in one pass: what the pipelined loop makes between two target copies, while
        neither the replay nor the target network changes; the target values of next states
        already valued since the last copy are read back (training/target_cache.py). The last loss."""
        cfg = self.config
        size = cfg.batch_size
        drawn, keys = self.replay.sample_keyed(size * m, self.rng, cfg.n_step, cfg.gamma)
        loss = math.nan
        with flushing_denormals():
            best = None if cfg.double_dqn else self.target_cache.best_next(self.target, drawn.next_states, keys,
                                                                          self.device.torch)
            for k in range(m):
                part = slice(k * size, (k + 1) * size)
                batch = Batch(*(None if a is None else a[part] for a in drawn))
                given = None if best is None else best[part]
                loss = dqn_update(self.q, self.target, self.optimizer, batch, cfg.gamma, cfg.huber_delta,
                                  cfg.grad_clip, cfg.double_dqn, self.device.torch, given)
        return loss

    def weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The online network's [out, in] weights and biases, as numpy copies (what the pipelined actor acts with)."""
        return self.q.numpy_weights()

    def sync_target(self) -> None:
        self.target.load_state_dict(self.q.state_dict())
        self.target_cache.clear()

    def after_step(self) -> None:
        """The step count moved on: the target network's hard copy every target_update_every steps."""
        cfg = self.config
        if self.step % cfg.target_update_every == 0:
            self.sync_target()

    def open_log(self) -> tuple[csv.DictWriter, TextIO]:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(self.config.to_json() + "\n")
        log_path = self.run_dir / "progress.csv"
        new_log = not log_path.exists() or self.step == 0
        if not new_log:
            truncate_log(log_path, self.step)
        # SIM115 ignored: the log stays open for the whole run (rows appended as it trains), closed by the loop
        log = open(log_path, "w" if new_log else "a", newline="")  # noqa: SIM115
        writer = csv.DictWriter(log, fieldnames=PROGRESS_FIELDS)
        if new_log:
            writer.writeheader()
        return writer, log

    def run(self, progress: bool = True) -> TrainResult:
        if self.config.loop_mode is LoopMode.PIPELINED:
            return run_pipelined(self, progress)
        return self._run_sync(progress)

    def _run_sync(self, progress: bool) -> TrainResult:
        cfg = self.config
        t0, start_step, interrupted = time.perf_counter(), self.step, False
        with loop_session(lambda: vector_env([_make_env(cfg)], same_step_autoreset=True), self.open_log,
                          cfg.total_steps, self.step, progress) as (envs, out):
            try:
                self._sync_steps(envs, out, t0, start_step)
            except KeyboardInterrupt:   # a second Ctrl-C, or one before the loop started
                interrupted = True
        self.save()
        interrupted = interrupted or out.stop.requested
        return TrainResult(self.step, time.perf_counter() - t0, self.run_dir, interrupted, start_step)

    def _sync_steps(self, envs: Any, out: LoopOutputs, t0: float, start_step: int) -> None:
        """The sync loop's steps: act, step the env while updating, store; until the run's end or Ctrl-C."""
        cfg = self.config
        obs, info = envs.reset(seed=cfg.seed + self.step)
        self._start_episode(_first(obs), _env0(info, "pose")["pose"])
        ep_reward, ep_len, loss, last_reward = 0.0, 0, float("nan"), float("nan")
        while self.step < cfg.total_steps and not out.stop.requested:
            epsilon = self.acting.schedule.value(self.step)
            action = self.act()
            envs.step_async(np.array([action]))
            if self.step >= cfg.learning_starts and self.step % cfg.train_every == 0:
                loss = self.update()
            obs, reward, terminated, truncated, info = envs.step_wait()
            self.step += 1
            self.after_step()
            done = bool(terminated[0] or truncated[0])
            final_obs = _unbatch(info["final_obs"]) if done else _first(obs)
            step_info = _unbatch(info["final_info"]) if done else _env0(info, "pose", "in_contact")
            frame, r, place = self.acting.observe(final_obs, step_info["pose"], float(reward[0]),
                                                  bool(np.asarray(step_info["in_contact"]).reshape(-1)[0]))
            self.replay.add(action, r, frame, bool(terminated[0]), place)
            ep_reward += r
            ep_len += 1
            if done:
                final = _unbatch(info["final_info"])
                out.writer.writerow({"step": self.step, "episode": self.episode, "episode_reward": ep_reward,
                                     "episode_length": ep_len, "epsilon": epsilon, "loss": loss,
                                     "coverage": float(np.asarray(final["coverage"]).reshape(-1)[0]),
                                     "collisions": int(np.asarray(final["collisions"]).reshape(-1)[0]),
                                     "steps_per_s": (self.step - start_step) / (time.perf_counter() - t0)})
                out.log.flush()
                last_reward = ep_reward
                self.episode += 1
                ep_reward, ep_len = 0.0, 0
                self._start_episode(_first(obs), _env0(info, "pose")["pose"])
            out.bar.update(1)
            if self.step % cfg.log_every == 0:
                out.bar.set_postfix(progress_postfix(last_reward, loss, epsilon))
            if cfg.eval_every and self.step % cfg.eval_every == 0:
                self.evaluate()
            if self.step % cfg.checkpoint_every == 0:
                self.save()

    def _start_episode(self, obs: dict[str, np.ndarray], pose: np.ndarray) -> None:
        """A new episode's first observation into the pipeline and the replay."""
        self.replay.start_episode(*self.acting.start_episode(obs, pose, self.rng))

    def evaluate(self) -> None:
        rows = evaluate_greedy(self.q, self.config, episodes=self.config.eval_episodes, steps=self.config.eval_steps)
        append_eval_rows(self.run_dir / "eval.csv", self.step, rows)


def _env0(info: dict, *keys: str) -> dict[str, np.ndarray]:
    """Env 0's entries `keys` of a vector env's batched info."""
    return {k: np.asarray(info[k])[0] for k in keys}


def _first(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Env 0's observation out of a vector env's batched one."""
    return {k: np.asarray(v)[0] for k, v in obs.items()}


def _unbatch(value) -> dict:
    """Env 0's entry of a vector env's final_obs / final_info (an object array of dicts, or a dict of arrays)."""
    if isinstance(value, np.ndarray):
        return value[0]
    return {k: np.asarray(v)[0] for k, v in value.items()}


def train(config: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True,
          device: Device | None = None) -> TrainResult:
    """Train `config` into `run_dir` (resuming its checkpoint with `resume`) on `device` (the CPU
    by default; training/device.py)."""
    trainer = Trainer(config, run_dir, device)
    if resume:
        trainer.load()
    return trainer.run(progress=progress)
