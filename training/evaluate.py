"""Evaluation on held-out maps: coverage, collisions per 1,000 steps, time stuck.

A policy is a function of the pipeline (the robot's perception and memory) to an action;
the safety shield of the robot can be put in front of any of them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from controller.actions import FORWARD
from controller.policy.onnx_policy import commit_turn
from controller.safety.near_field import NearField
from controller.safety.shield import shield_perceived
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.maps import HELDOUT_SEEDS
from training.pipeline import ObservationPipeline

if TYPE_CHECKING:   # torch only for training's greedy evaluation: `mmqn eval` runs ONNX models without it
    import torch

Policy = Callable[[ObservationPipeline], int]
STUCK_TURNS = 25  # turning in place for more than 5 s (25 periods) counts as stuck


@dataclass(frozen=True)
class EpisodeResult:
    coverage: float
    seen: float
    collisions: int
    steps: int
    stuck_steps: int
    reward: float
    vetoes: int

    def row(self) -> dict[str, float]:
        return {"coverage": self.coverage, "seen": self.seen,
                "collisions_per_1000": 1000.0 * self.collisions / max(self.steps, 1),
                "stuck_fraction": self.stuck_steps / max(self.steps, 1), "reward": self.reward,
                "vetoes": self.vetoes}


def run_episode(env: ExplorationEnv, pipeline: ObservationPipeline, policy: Policy, *, seed: int,
                map_seed: int, family: str, steps: int, use_shield: bool,
                commit_turns: bool = False) -> EpisodeResult:
    obs, info = env.reset(seed=seed, options={"family": family, "map_seed": map_seed})
    pipeline.reset(obs)
    config = pipeline.controller
    shield_cfg, velocities, dt = config.shield_config(), config.action_velocities(), config.control_period_s
    near = NearField(config.near_field_config())     # the controller's shield remembers as Controller.step does
    reward_sum, turning, stuck, vetoes, driven = 0.0, 0, 0, 0, None
    for _ in range(steps):
        action = policy(pipeline)
        if commit_turns:
            action = commit_turn(action, driven)
        if use_shield:
            p = pipeline.perceiver.perception()
            near.observe(pipeline.perceiver.ir, p.ranges, config.perception.min_range)
            decision = shield_perceived(action, pipeline.perceiver, p, shield_cfg, near.blocking())
            action, vetoes = decision.action, vetoes + int(decision.vetoed)
            near.move(velocities[action][0] * dt, velocities[action][1] * dt, dt)
        obs, reward, terminated, truncated, info = env.step(action)
        if use_shield and info["collision"]:       # the bumper: kept as Controller.step keeps it
            near.bumped(*velocities[action], pipeline.perceiver.ir, pipeline.perceiver.perception().ranges,
                        (shield_cfg.left_columns, shield_cfg.right_columns))
        driven = action
        pipeline.step(obs)
        reward_sum += reward
        turning = 0 if action == FORWARD else turning + 1
        stuck += int(turning > STUCK_TURNS)
        if terminated or truncated:
            break
    return EpisodeResult(info["coverage"], info["seen"], info["collisions"], info["steps"], stuck, reward_sum, vetoes)


def q_policy(q: torch.nn.Module) -> Policy:
    import torch

    def act(pipeline: ObservationPipeline) -> int:
        with torch.no_grad():
            return int(torch.argmax(q(torch.from_numpy(pipeline.state[None, :]))[0]))
    return act


def evaluate_greedy(q: torch.nn.Module, config, episodes: int, steps: int) -> list[dict[str, float]]:
    """The greedy policy with and without the shield on the first held-out maps, one per family in turn."""
    env = ExplorationEnv(EnvConfig(families=config.families, map_seeds=HELDOUT_SEEDS,
                                   max_episode_steps=steps))
    pipeline = ObservationPipeline(config.memory_frames, _controller(config), env.config.world.ir.max_range)
    rows = []
    try:
        for k in range(episodes):
            family = config.families[k % len(config.families)]
            for use_shield in (False, True):
                result = run_episode(env, pipeline, q_policy(q), seed=k, map_seed=HELDOUT_SEEDS[k],
                                     family=family, steps=steps, use_shield=use_shield,
                                     commit_turns=config.turn_commitment)
                rows.append({"family": family, "map_seed": HELDOUT_SEEDS[k], "shield": use_shield,
                             **result.row()})
    finally:
        env.close()
    return rows


def _controller(config):
    from controller.core.config import ControllerConfig

    return ControllerConfig(memory_frames=config.memory_frames)
