"""Evaluation on held-out maps: coverage (at the end, at 300 s and 900 s), contacts per
1,000 steps, time stuck, whether and when the robot left its start room, rooms visited.

A policy is a function of the pipeline (the robot's perception and memory) to an action;
the safety shield of the robot can be put in front of any of them. A sim-only policy (the
frontier ceiling, training/frontier.py) also implements `SimOnly`: before each action it is
shown `SimView`, the env's true pose and raw depth image, which no robot policy sees.

Rooms are hil_sim.world.paths.Rooms of the map (cores at least 0.4 m from any wall, joined by
doorways): the start room is the room of the start pose; a run left it at the first step
whose pose lies in another room. On a map of one room no run can leave it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from controller.actions import FORWARD
from controller.policy.onnx_policy import commit_turn
from controller.safety.near_field import NearField
from controller.safety.shield import shield_perceived
from hil_sim.world.config import CameraConfig
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.maps import HELDOUT_SEEDS
from hil_sim.world.odometry import OdomDriftConfig
from hil_sim.world.paths import PATH_MARGIN_M, FreeSpace, Rooms
from training.acting import numpy_q
from training.pipeline import ObservationPipeline

if TYPE_CHECKING:   # torch only for training's greedy evaluation: `mmqn eval` runs ONNX models without it
    import torch

Policy = Callable[[ObservationPipeline], int]
STUCK_TURNS = 25  # turning in place for more than 5 s (25 periods) counts as stuck
COVERAGE_AT_S = (300, 900)   # coverage is also reported at these times (1,500 and 4,500 steps at 0.2 s)


@dataclass(frozen=True)
class SimView:
    """What a sim-only policy sees beyond the robot's perception, each step before it acts."""

    pose: tuple[float, float, float]   # the true pose: metres, radians (map frame)
    depth: np.ndarray                  # the env's depth image, metres, 0.0 = no return
    collision: bool                    # the step that led here began a contact
    extent_m: tuple[float, float]      # the map's width and height
    camera: CameraConfig


@runtime_checkable
class SimOnly(Protocol):
    def observe(self, view: SimView) -> None: ...


@runtime_checkable
class Driven(Protocol):
    """A policy told, after each step, the action the robot drove: its own, or the shield's turn
    where the shield vetoed its forward (the controller knows this; the robot could run it)."""

    def driven(self, action: int) -> None: ...


@dataclass(frozen=True)
class EpisodeResult:
    coverage: float
    seen: float
    collisions: int                    # contacts: each new collision once
    steps: int
    stuck_steps: int
    reward: float
    vetoes: int
    coverage_at: dict[int, float] = field(default_factory=dict)   # s -> coverage then, where the run got there
    left_start_room_s: float | None = None   # the time the pose was first in another room
    rooms_visited: int = 1
    rooms_on_map: int = 1                    # reachable from the start

    def row(self) -> dict[str, float]:
        """The figures training's eval.csv logs (its columns: kept as they are)."""
        return {"coverage": self.coverage, "seen": self.seen,
                "collisions_per_1000": 1000.0 * self.collisions / max(self.steps, 1),
                "stuck_fraction": self.stuck_steps / max(self.steps, 1), "reward": self.reward,
                "vetoes": self.vetoes}

    def metrics(self) -> dict[str, Any]:
        """row() and `mmqn eval`'s further figures, None where one does not exist (coverage at a
        time the run did not reach, the time to leave a start room it never left)."""
        return {**self.row(),
                **{f"coverage_{s}s": self.coverage_at.get(s) for s in COVERAGE_AT_S},
                "left_start_room": self.left_start_room_s is not None,
                "left_start_room_s": self.left_start_room_s,
                "rooms_visited": self.rooms_visited, "rooms_on_map": self.rooms_on_map}


class RoomLog:
    """The rooms a run's poses lie in (module docstring)."""

    def __init__(self, env: ExplorationEnv, pose: np.ndarray) -> None:
        grid = env.grid
        space = FreeSpace(grid, env.config.world.robot.radius + PATH_MARGIN_M)
        self.rooms = Rooms(grid, space)
        self.start = self.rooms.room(float(pose[0]), float(pose[1]))
        self.on_map = len(self.rooms.reachable_rooms(space.paths_to(float(pose[0]), float(pose[1]))))
        self.visited = {self.start} - {0}
        self.left_s: float | None = None

    def observe(self, pose: np.ndarray, t: float) -> None:
        room = self.rooms.room(float(pose[0]), float(pose[1]))
        if room:
            self.visited.add(room)
            if self.left_s is None and room != self.start:
                self.left_s = t


def run_episode(env: ExplorationEnv, pipeline: ObservationPipeline, policy: Policy, *, seed: int,
                map_seed: int, family: str, steps: int, use_shield: bool,
                commit_turns: bool = False) -> EpisodeResult:
    obs, info = env.reset(seed=seed, options={"family": family, "map_seed": map_seed})
    pipeline.reset(obs, info["pose"], seed)
    config = pipeline.controller
    shield_cfg, velocities, dt = config.shield_config(), config.action_velocities(), config.control_period_s
    near = NearField(config.near_field_config())     # the controller's shield remembers as Controller.step does
    reward_sum, turning, stuck, vetoes, driven = 0.0, 0, 0, 0, None
    rooms, coverage_at = RoomLog(env, info["pose"]), {}
    sim_only = isinstance(policy, SimOnly)
    extent = (env.grid.cols * env.grid.resolution, env.grid.rows * env.grid.resolution)
    for _ in range(steps):
        if sim_only:
            policy.observe(SimView(tuple(float(v) for v in info["pose"]), obs["depth"], bool(info["collision"]),
                                   extent, env.config.world.camera))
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
        if isinstance(policy, Driven):
            policy.driven(action)
        pipeline.step(obs, info["pose"])
        reward_sum += reward
        turning = 0 if action == FORWARD else turning + 1
        stuck += int(turning > STUCK_TURNS)
        rooms.observe(info["pose"], info["steps"] * dt)
        for s in COVERAGE_AT_S:
            if abs(info["steps"] * dt - s) < dt / 2:
                coverage_at[s] = info["coverage"]
        if terminated or truncated:
            break
    return EpisodeResult(info["coverage"], info["seen"], info["collisions"], info["steps"], stuck, reward_sum, vetoes,
                         coverage_at, rooms.left_s, max(len(rooms.visited), 1), max(rooms.on_map, 1))


def q_policy(q: torch.nn.Module) -> Policy:
    import torch

    def act(pipeline: ObservationPipeline) -> int:
        with torch.no_grad():
            return int(torch.argmax(q(torch.from_numpy(pipeline.state[None, :]))[0]))
    return act


def numpy_policy(weights: Sequence[tuple[np.ndarray, np.ndarray]]) -> Policy:
    """The greedy policy of a numpy copy of the weights (training/acting.py's forward pass): what
    the pipelined loop's evaluation process drives (training/eval_worker.py), without torch."""
    def act(pipeline: ObservationPipeline) -> int:
        return int(np.argmax(numpy_q(weights, pipeline.state)))
    return act


def evaluate_greedy(q: torch.nn.Module, config, episodes: int, steps: int) -> list[dict[str, float]]:
    """The torch network's greedy policy: evaluate_policy."""
    return evaluate_policy(q_policy(q), config, episodes, steps)


def evaluate_policy(policy: Policy, config, episodes: int, steps: int) -> list[dict[str, float]]:
    """A greedy policy with and without the shield on the first held-out maps, one per family in turn."""
    env = ExplorationEnv(EnvConfig(families=config.families, map_seeds=HELDOUT_SEEDS,
                                   max_episode_steps=steps))
    pipeline = ObservationPipeline(config.memory_frames, config.controller_config(), env.config.world.ir.max_range,
                                   OdomDriftConfig(scale=config.odom_drift))
    rows = []
    try:
        for k in range(episodes):
            family = config.families[k % len(config.families)]
            for use_shield in (False, True):
                result = run_episode(env, pipeline, policy, seed=k, map_seed=HELDOUT_SEEDS[k],
                                     family=family, steps=steps, use_shield=use_shield,
                                     commit_turns=config.turn_commitment)
                rows.append({"family": family, "map_seed": HELDOUT_SEEDS[k], "shield": use_shield,
                             **result.row()})
    finally:
        env.close()
    return rows
