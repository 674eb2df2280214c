"""How training drives: one implementation for both training loops (training/train.py).

The env's observations go through the robot's perception (training/pipeline.py); the action is
ε-greedy on the network's Q-values and then the controller's turn commitment, so training drives
as the robot does and the replay learns from the action driven; the reward the replay stores is
the env's plus the visit bonus for ground new to the place memory (never on a contact).

The synchronous loop acts in the learner's process with the torch network; the pipelined loop
acts in the env's worker process (training/actor.py) with the numpy copy of the weights it is
sent (`numpy_q`). Either way the choices below are the same code.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller.learning.reward import visit_bonus
from controller.policy.onnx_policy import EpsilonSchedule, commit_turn, epsilon_greedy
from hil_sim.world.env import EnvConfig
from hil_sim.world.maps import TRAIN_SEEDS
from hil_sim.world.odometry import OdomDriftConfig
from training.config import TrainConfig
from training.pipeline import ObservationPipeline


def env_config(config: TrainConfig, map_seeds: range = TRAIN_SEEDS) -> EnvConfig:
    return EnvConfig(families=config.families, map_seeds=map_seeds, max_episode_steps=config.max_episode_steps,
                     reward=config.reward)


class Acting:
    """The state the network sees, the action driven and the reward learnt, step by step."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        self.pipeline = ObservationPipeline(config.memory_frames, config.controller_config(),
                                            env_config(config).world.ir.max_range,
                                            OdomDriftConfig(scale=config.odom_drift))
        self.schedule = EpsilonSchedule(config.epsilon_start, config.epsilon_end, config.epsilon_anneal_steps)
        self.driven: int | None = None   # the action driven last step (None at an episode's start)

    @property
    def state(self) -> np.ndarray:
        """The network's input now: the scaled stack, then the place input if any."""
        return self.pipeline.state

    def start_episode(self, obs: dict[str, np.ndarray], pose: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
        """A new episode's first observation: (its scaled frame, its place input) for the replay.
        With a place input the odometry's drift is drawn from `rng` (seeded, checkpointed)."""
        seed = int(rng.integers(2**63)) if self.config.place_input is not None else 0
        frame = self.pipeline.reset(obs, pose, seed) * self.pipeline.scale
        self.driven = None
        return frame, self.pipeline.place

    def choose(self, q: np.ndarray, step: int, rng: np.random.Generator) -> int:
        """ε-greedy at this step's ε, then the turn commitment."""
        action = epsilon_greedy(q, self.schedule.value(step), rng)
        if self.config.turn_commitment:
            action = commit_turn(action, self.driven)
        self.driven = action
        return action

    def observe(self, obs: dict[str, np.ndarray], pose: np.ndarray, reward: float,
                in_contact: bool) -> tuple[np.ndarray, float, np.ndarray | None]:
        """The step's result: (the scaled frame, the reward learnt, the place input) for the replay."""
        frame = self.pipeline.step(obs, pose) * self.pipeline.scale
        r = float(reward)
        if not in_contact:   # a contact earns no novelty
            r += visit_bonus(self.pipeline.visit_weight, self.config.reward)
        return frame, r, self.pipeline.place


def numpy_q(weights: Sequence[tuple[np.ndarray, np.ndarray]], state: np.ndarray) -> np.ndarray:
    """The Q-network's forward pass (training/dqn.py's QNetwork: ReLU between layers) in numpy,
    on [out, in] weights: what the pipelined loop's actor acts with."""
    x = state
    for w, b in weights[:-1]:
        x = np.maximum(w @ x + b, 0.0)
    w, b = weights[-1]
    return w @ x + b
