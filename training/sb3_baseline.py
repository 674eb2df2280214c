"""An outside reference: Stable-Baselines3's DQN on the same env, perception and steps.

SB3 sees exactly our network input (the robot's perception pipeline, stacked and scaled)
through `PerceptionStateEnv`, with the paper's network and our DQN settings, so any
difference in the evaluation table is the implementation, not the problem.
"""

from __future__ import annotations

import io
from pathlib import Path

import gymnasium as gym
import numpy as np

from controller.core.config import ControllerConfig
from controller.validation import write_atomic
from hil_sim.world.env import ExplorationEnv
from training.config import TrainConfig
from training.eval_policies import Candidate
from training.evaluate import Policy
from training.pipeline import ObservationPipeline
from training.train import env_config


class PerceptionStateEnv(gym.Env):
    """The exploration env seen through the robot's perception: a flat, scaled state."""

    metadata = {"render_modes": []}

    def __init__(self, config: TrainConfig) -> None:
        self.inner = ExplorationEnv(env_config(config))
        self.pipeline = ObservationPipeline(config.memory_frames, ControllerConfig(memory_frames=config.memory_frames),
                                            self.inner.config.world.ir.max_range)
        width = self.pipeline.stack.width
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(width,), dtype=np.float32)
        self.action_space = self.inner.action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs, info = self.inner.reset(seed=seed, options=options)
        self.pipeline.reset(obs)
        return self.pipeline.state.copy(), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.inner.step(action)
        self.pipeline.step(obs)
        return self.pipeline.state.copy(), reward, terminated, truncated, info

    def close(self) -> None:
        self.inner.close()


def train_sb3_dqn(config: TrainConfig, out: Path | None, progress: bool = False, callback=None):
    """SB3's DQN with our settings; saved to `out` unless None (the training bench only times it)."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    env = PerceptionStateEnv(config)
    model = DQN(
        "MlpPolicy", env, learning_rate=config.learning_rate, buffer_size=config.replay_size,
        learning_starts=config.learning_starts, batch_size=config.batch_size, gamma=config.gamma,
        train_freq=config.train_every, gradient_steps=1, target_update_interval=config.target_update_every,
        exploration_fraction=config.epsilon_anneal_steps / config.total_steps,
        exploration_initial_eps=config.epsilon_start, exploration_final_eps=config.epsilon_end,
        max_grad_norm=config.grad_clip, policy_kwargs={"net_arch": list(config.hidden)}, seed=config.seed,
        device="cpu", verbose=0,
    )
    # A logger with no output: SB3's default makes a /tmp/SB3-<date> folder per run, even silent.
    model.set_logger(Logger(folder=None, output_formats=[]))
    try:
        model.learn(total_timesteps=config.total_steps, progress_bar=progress, callback=callback)
    finally:
        env.close()
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()   # saved whole, then renamed into place: never half a model file
        model.save(buffer)
        write_atomic(out, buffer.getvalue())
    return model


def sb3_candidate(path: Path, memory_frames: int, commit_turns: bool = True) -> Candidate:
    from stable_baselines3 import DQN

    from controller.errors import UserInputError

    try:
        model = DQN.load(path, device="cpu")
    except Exception as error:   # SB3's loader fails in many ways on a damaged zip: name the file
        raise UserInputError(f"--sb3 {path}: expected a Stable-Baselines3 DQN model (from mmqn sb3), could not "
                             f"load it ({type(error).__name__}: {' '.join(str(error).split())[:120]})") from None

    def make() -> Policy:
        return lambda pipeline: int(model.predict(pipeline.state, deterministic=True)[0])
    suffix = "" if commit_turns else ", no commitment"
    return Candidate(f"SB3 DQN (memory {memory_frames}{suffix})", memory_frames, make, commit_turns)
