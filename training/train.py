"""`train(config, run_dir)`: DQN on the pybullet world through the robot's perception.

The env runs in a worker process (gymnasium's AsyncVectorEnv) and steps while the learner
updates, so both cores work. Seeded and reproducible for a given seed and machine; a
checkpoint (weights, optimizer, replay, RNG, counters) every `checkpoint_every` steps and
on Ctrl-C lets `resume=True` continue. The pybullet world itself cannot be saved: a
resumed run starts a fresh episode, seeded from the step it resumes at.
"""

from __future__ import annotations

import csv
import functools
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from controller.learning.replay import FrameReplay
from controller.learning.reward import visit_bonus
from controller.policy.onnx_policy import EpsilonSchedule, commit_turn, epsilon_greedy
from controller.state_keys import under_prefix, with_prefix
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.maps import TRAIN_SEEDS
from hil_sim.world.odometry import OdomDriftConfig
from hil_sim.world.vector import vector_env
from training.checkpoint import load_checkpoint, restore_rng, rng_state, save_checkpoint
from training.config import TrainConfig
from training.dqn import QNetwork, dqn_update, load_optimizer_state_arrays, optimizer_state_arrays
from training.evaluate import evaluate_greedy
from training.pipeline import ObservationPipeline
from training.run_log import PROGRESS_FIELDS, StopRequest, TrainResult, progress_postfix, truncate_log


def env_config(config: TrainConfig, map_seeds: range = TRAIN_SEEDS) -> EnvConfig:
    return EnvConfig(families=config.families, map_seeds=map_seeds, max_episode_steps=config.max_episode_steps,
                     reward=config.reward)


def _make_env(config: TrainConfig):
    return functools.partial(_worker_env, env_config(config))


def _worker_env(config: EnvConfig) -> ExplorationEnv:
    """Runs in the env worker: a terminal's Ctrl-C reaches the whole process group, and
    only the learner may act on it (StopRequest), or the worker dies mid-step."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return ExplorationEnv(config)


class Trainer:
    def __init__(self, config: TrainConfig, run_dir: Path) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        # One intra-op thread: the env worker has the other core, a 512-256 MLP at batch 32 gains
        # nothing from more, and on a busy machine torch's spinning OpenMP threads made an update
        # 25x slower (7 ms with one thread, 180 ms with two, measured beside two busy processes).
        torch.set_num_threads(1)
        self.controller = config.controller_config()
        width = self.controller.expected_contract().width
        place = config.place_input
        torch.manual_seed(config.seed)
        self.q = QNetwork(width, config.hidden)
        self.target = QNetwork(width, config.hidden)
        self.target.load_state_dict(self.q.state_dict())
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=config.learning_rate)
        self.replay = FrameReplay(config.replay_size, config.memory_frames, self.controller.perception.columns,
                                  0 if place is None else place.width)
        self.rng = np.random.default_rng(config.seed)
        self.schedule = EpsilonSchedule(config.epsilon_start, config.epsilon_end, config.epsilon_anneal_steps)
        self.step = 0
        self.episode = 0
        self.driven: int | None = None   # the action driven last step (None at an episode's start)
        self.pipeline = ObservationPipeline(config.memory_frames, self.controller,
                                            env_config(config).world.ir.max_range,
                                            OdomDriftConfig(scale=config.odom_drift))

    # -- checkpoint ---------------------------------------------------------------------

    def save(self) -> None:
        weights = with_prefix("q.", {k: v.detach().numpy() for k, v in self.q.state_dict().items()})
        weights.update(with_prefix("target.", {k: v.detach().numpy() for k, v in self.target.state_dict().items()}))
        save_checkpoint(self.run_dir / "checkpoint", weights=weights,
                        optimizer=optimizer_state_arrays(self.optimizer), replay=self.replay.get_state(),
                        state={"step": self.step, "episode": self.episode, "rng": rng_state(self.rng),
                               "torch_rng": torch.get_rng_state().tolist(), "config": self.config.to_json()})

    def load(self) -> None:
        weights, optimizer, replay, state = load_checkpoint(self.run_dir / "checkpoint")
        saved = TrainConfig.from_json(state["config"])
        if replace(saved, total_steps=self.config.total_steps) != self.config:  # a resume may train longer
            raise ValueError(f"{self.run_dir}: the checkpoint was made with another config "
                             f"(hash {saved.hash[:12]}, this run {self.config.hash[:12]})")
        self.q.load_state_dict({k: torch.from_numpy(v) for k, v in under_prefix(weights, "q.").items()})
        self.target.load_state_dict({k: torch.from_numpy(v) for k, v in under_prefix(weights, "target.").items()})
        load_optimizer_state_arrays(self.optimizer, optimizer)
        self.replay.set_state(replay)
        self.rng = restore_rng(state["rng"])
        torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
        self.step, self.episode = int(state["step"]), int(state["episode"])

    # -- the loop -----------------------------------------------------------------------

    def act(self, epsilon: float) -> int:
        """ε-greedy, then the controller's turn commitment: training drives as the robot does,
        and the replay learns from the action driven."""
        with torch.no_grad():
            q = self.q(torch.from_numpy(self.pipeline.state[None, :]))[0].numpy()
        action = epsilon_greedy(q, epsilon, self.rng)
        if self.config.turn_commitment:
            action = commit_turn(action, self.driven)
        self.driven = action
        return action

    def run(self, progress: bool = True) -> TrainResult:
        from tqdm import tqdm

        cfg = self.config
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(cfg.to_json() + "\n")
        log_path = self.run_dir / "progress.csv"
        new_log = not log_path.exists() or self.step == 0
        if not new_log:
            truncate_log(log_path, self.step)
        # SIM115 ignored: the log stays open for the whole run (rows appended as it trains), closed in the finally
        log = open(log_path, "w" if new_log else "a", newline="")  # noqa: SIM115
        writer = csv.DictWriter(log, fieldnames=PROGRESS_FIELDS)
        if new_log:
            writer.writeheader()
        envs = vector_env([_make_env(cfg)], same_step_autoreset=True)
        t0, start_step, interrupted = time.perf_counter(), self.step, False
        stop = StopRequest.install()
        bar = tqdm(total=cfg.total_steps, initial=self.step, disable=not progress, unit="step", smoothing=0.05)
        try:
            obs, info = envs.reset(seed=cfg.seed + self.step)
            self._start_episode(_first(obs), _env0(info, "pose")["pose"])
            ep_reward, ep_len, loss, last_reward = 0.0, 0, float("nan"), float("nan")
            while self.step < cfg.total_steps and not stop.requested:
                epsilon = self.schedule.value(self.step)
                action = self.act(epsilon)
                envs.step_async(np.array([action]))
                if self.step >= cfg.learning_starts and self.step % cfg.train_every == 0:
                    batch = self.replay.sample(cfg.batch_size, self.rng, cfg.n_step, cfg.gamma)
                    loss = dqn_update(self.q, self.target, self.optimizer, batch, cfg.gamma, cfg.huber_delta,
                                      cfg.grad_clip, cfg.double_dqn)
                obs, reward, terminated, truncated, info = envs.step_wait()
                self.step += 1
                if self.step % cfg.target_update_every == 0:
                    self.target.load_state_dict(self.q.state_dict())
                done = bool(terminated[0] or truncated[0])
                final_obs = _unbatch(info["final_obs"]) if done else _first(obs)
                step_info = _unbatch(info["final_info"]) if done else _env0(info, "pose", "in_contact")
                frame = self.pipeline.step(final_obs, step_info["pose"]) * self.pipeline.scale
                r = float(reward[0])
                if not bool(np.asarray(step_info["in_contact"]).reshape(-1)[0]):   # a contact earns no novelty
                    r += visit_bonus(self.pipeline.visit_weight, cfg.reward)
                self.replay.add(action, r, frame, bool(terminated[0]), self.pipeline.place)
                ep_reward += r
                ep_len += 1
                if done:
                    final = _unbatch(info["final_info"])
                    writer.writerow({"step": self.step, "episode": self.episode, "episode_reward": ep_reward,
                                     "episode_length": ep_len, "epsilon": epsilon, "loss": loss,
                                     "coverage": float(np.asarray(final["coverage"]).reshape(-1)[0]),
                                     "collisions": int(np.asarray(final["collisions"]).reshape(-1)[0]),
                                     "steps_per_s": (self.step - start_step) / (time.perf_counter() - t0)})
                    log.flush()
                    last_reward = ep_reward
                    self.episode += 1
                    ep_reward, ep_len = 0.0, 0
                    self._start_episode(_first(obs), _env0(info, "pose")["pose"])
                bar.update(1)
                if self.step % cfg.log_every == 0:
                    bar.set_postfix(progress_postfix(last_reward, loss, epsilon))
                if cfg.eval_every and self.step % cfg.eval_every == 0:
                    self._evaluate()
                if self.step % cfg.checkpoint_every == 0:
                    self.save()
        except KeyboardInterrupt:   # a second Ctrl-C, or one before the loop started
            interrupted = True
        finally:
            stop.restore()
            bar.close()
            envs.close()
            log.close()
        self.save()
        interrupted = interrupted or stop.requested
        return TrainResult(self.step, time.perf_counter() - t0, self.run_dir, interrupted, start_step)

    def _start_episode(self, obs: dict[str, np.ndarray], pose: np.ndarray) -> None:
        """A new episode's first observation into the pipeline and the replay. With a place input
        its odometry's drift is drawn from the trainer's generator (seeded, checkpointed)."""
        seed = int(self.rng.integers(2**63)) if self.config.place_input is not None else 0
        frame = self.pipeline.reset(obs, pose, seed) * self.pipeline.scale
        self.replay.start_episode(frame, self.pipeline.place)
        self.driven = None

    def _evaluate(self) -> None:
        rows = evaluate_greedy(self.q, self.config, episodes=self.config.eval_episodes, steps=self.config.eval_steps)
        path = self.run_dir / "eval.csv"
        new = not path.exists()
        with open(path, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=("step", *rows[0].keys()))
            if new:
                writer.writeheader()
            for row in rows:
                writer.writerow({"step": self.step, **row})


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


def train(config: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True) -> TrainResult:
    trainer = Trainer(config, run_dir)
    if resume:
        trainer.load()
    return trainer.run(progress=progress)
