"""The gymnasium env: the pybullet world seen through the robot's raw sensors.

Observations are raw readings, not the perception vector, so the controller's own
perception code (fusion, filter, memory stack) turns them into the network's input
in training exactly as on the robot. No return in `depth` is 0.0 (docs/design.md §1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controller.learning.reward import RewardConfig, nearest_obstacle, reward
from controller.perception.fusion import Perception, PerceptionConfig, perceive
from hil_sim.world.config import ConfigError, WorldConfig
from hil_sim.world.coverage import CoverageTracker
from hil_sim.world.faults import Delivery, FaultInjector, nan_array
from hil_sim.world.grid import GridMap, MapFamily, sample_free_pose
from hil_sim.world.maps import TRAIN_SEEDS, generate_map
from hil_sim.world.physics import World

ALL_FAMILIES = tuple(f.value for f in MapFamily)


def encode_ir(ir: np.ndarray, max_range: float) -> np.ndarray:
    """REP 117 ranges to the env's finite encoding: -Inf -> 0.0, +Inf -> max_range.

    gymnasium's checker warns on infinite Box bounds, so the observation holds finite
    values; no real reading is below min_range (> 0) or above max_range, so the
    encoding is lossless and `decode_ir` undoes it. NaN (invalid) stays NaN.
    """
    out = np.asarray(ir, dtype=np.float32).copy()
    out[out == -np.inf] = 0.0
    out[out == np.inf] = max_range
    return out


def decode_ir(encoded: np.ndarray, max_range: float) -> np.ndarray:
    """The env's IR observation back to REP 117 ranges, for the controller's perception."""
    out = np.asarray(encoded, dtype=np.float32).copy()
    out[out <= 0.0] = -np.inf
    out[out >= np.float32(max_range)] = np.inf
    return out


@dataclass(frozen=True)
class EnvConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    families: tuple[str, ...] = ALL_FAMILIES
    map_seeds: range = TRAIN_SEEDS
    max_episode_steps: int = 1000
    # Off by default: ending on contact means the agent never learns to back out (docs/design.md §9).
    terminate_on_collision: bool = False
    random_start: bool = True
    reward: RewardConfig = field(default_factory=RewardConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)

    def __post_init__(self) -> None:
        valid = list(ALL_FAMILIES)
        if not self.families or any(f not in valid for f in self.families):
            raise ConfigError(f"EnvConfig.families = {self.families!r}: expected a non-empty subset of {valid}")
        if not isinstance(self.map_seeds, range) or len(self.map_seeds) == 0 or self.map_seeds.start < 0:
            raise ConfigError(f"EnvConfig.map_seeds = {self.map_seeds!r}: expected a non-empty range of seeds >= 0")
        steps = self.max_episode_steps
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ConfigError(f"EnvConfig.max_episode_steps = {steps!r}: expected an integer >= 1")


class ExplorationEnv(gym.Env):
    """Explore a seeded building without hitting anything (Dooraki & Lee, 2018)."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ConfigError(f"render_mode = {render_mode!r}: expected None "
                              "(use hil_sim.world.map_render.render_map_png)")
        self.config = config or EnvConfig()
        cam = self.config.world.camera
        self.observation_space = spaces.Dict({
            "depth": spaces.Box(0.0, cam.max_range, shape=(cam.height, cam.width), dtype=np.float32),
            "ir": spaces.Box(0.0, self.config.world.ir.max_range, shape=(3,), dtype=np.float32),
            "battery": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
        })
        self.action_space = spaces.Discrete(3)
        self._velocities = self.config.world.robot.action_velocities()
        self._grid = generate_map(self.config.families[0], self.config.map_seeds[0], self.config.world.map)
        self.world = World(self.config.world, self._grid)
        self._steps = 0
        self._rng = np.random.default_rng(0)
        self._coverage = CoverageTracker(self._grid, self.config.world.robot.radius)
        self._last: dict[str, Delivery[Any] | None] = {}
        self._injectors: dict[str, FaultInjector[Any]] = {}
        self._trajectory: list[tuple[float, float, float]] = []

    # -- gymnasium API ----------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"family", "map_seed", "start_pose"}
        if unknown:
            raise ConfigError(f"reset options {sorted(unknown)}: expected only family, map_seed, start_pose")
        cfg = self.config
        family = options.get("family") or cfg.families[int(self.np_random.integers(len(cfg.families)))]
        map_seed = options.get("map_seed")
        if map_seed is None:
            map_seed = cfg.map_seeds[int(self.np_random.integers(len(cfg.map_seeds)))]
        grid = self._grid
        if (grid.family.value, grid.seed) != (str(family), int(map_seed)):
            grid = generate_map(family, int(map_seed), cfg.world.map)
        self._rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        if grid is not self._grid:
            self._grid = grid
            self.world.load(grid)
        self.world.reset_robot(self._start_pose(grid, options.get("start_pose")))
        self._steps = 0
        self._coverage = CoverageTracker(grid, cfg.world.robot.radius)
        faults = cfg.world.faults
        self._injectors = {
            "depth": FaultInjector(faults.depth, self._spawn_rng(), nan_array),
            "ir": FaultInjector(faults.ir, self._spawn_rng(), nan_array),
            "battery": FaultInjector(faults.battery, self._spawn_rng(), nan_array),
        }
        self._last = {"depth": None, "ir": None, "battery": None}
        self._trajectory = [self.world.pose()]
        obs, fresh, perception = self._sense()
        return obs, self._info(fresh, collision=False, in_contact=False, docked=False, perception=perception)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action = {action!r}: expected an integer in {{0 left, 1 right, 2 forward}}")
        action = int(action)
        linear, angular = self._velocities[action]
        outcome = self.world.step(linear, angular)
        self._steps += 1
        period = self.config.world.moving.period_steps
        if period and self._steps % period == 0 and self.world.movable:
            self.world.move_obstacles(self._rng)
        obs, fresh, perception = self._sense()
        nearest = nearest_obstacle(perception.ranges, self.config.reward)
        r = reward(action, nearest, outcome.in_contact, self.config.reward, self._new_cells)
        terminated = bool(outcome.in_contact and self.config.terminate_on_collision)
        truncated = self._steps >= self.config.max_episode_steps
        info = self._info(fresh, collision=outcome.new_collision, in_contact=outcome.in_contact,
                          docked=outcome.docked, perception=perception)
        return obs, float(r), terminated, truncated, info

    def close(self) -> None:
        self.world.close()

    # -- helpers ----------------------------------------------------------------

    def perceive(self, obs: dict[str, np.ndarray]) -> Perception:
        """The controller's perception of an observation (IR decoded back to REP 117)."""
        ir = decode_ir(obs["ir"], self.config.world.ir.max_range)
        return perceive(obs["depth"], ir, self.config.perception)

    @property
    def grid(self) -> GridMap:
        return self._grid

    @property
    def coverage(self) -> CoverageTracker:
        return self._coverage

    @property
    def trajectory(self) -> np.ndarray:
        return np.asarray(self._trajectory, dtype=np.float64)

    def _spawn_rng(self) -> np.random.Generator:
        return np.random.default_rng(int(self._rng.integers(2**63)))

    def _start_pose(self, grid: GridMap, requested) -> tuple[float, float, float]:
        if requested is not None:
            return tuple(float(v) for v in requested)  # World.reset_robot checks it against the map
        if self.config.world.start_pose is not None:
            return self.config.world.start_pose
        if not self.config.random_start:
            return grid.start
        avoid = [(grid.dock.x, grid.dock.y, 0.6)] + [
            (b.x, b.y, math.hypot(b.half_x, b.half_y) + 0.05) for b in self.world.movable
        ]
        x, y, _ = sample_free_pose(grid, self.np_random, self.config.world.robot.radius + 0.1, avoid=avoid)
        return x, y, float(self.np_random.uniform(-math.pi, math.pi))

    def _sense(self):
        now = self.world.time
        readings = {
            "depth": self.world.depth(self._rng),
            "ir": self.world.ir(self._rng),
            "battery": np.array([self.world.battery_reading().percentage], dtype=np.float32),
        }
        fresh = {}
        for name, value in readings.items():
            delivered = self._injectors[name].push(now, value)
            fresh[name] = delivered is not None
            if delivered is not None:
                self._last[name] = delivered
        depth = self._current("depth", readings)
        ir = self._current("ir", readings)
        battery = self._current("battery", readings)
        perception = perceive(depth, ir, self.config.perception)
        x, y, yaw = self.world.pose()
        self._trajectory.append((x, y, yaw))
        self._new_cells = self._coverage.visit(x, y)
        self._coverage.see(depth, (x, y, yaw), self.config.world.camera)
        obs = {
            "depth": np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32),
            "ir": encode_ir(ir, self.config.world.ir.max_range),
            "battery": np.clip(np.nan_to_num(battery, nan=0.0), 0.0, 1.0).astype(np.float32),
        }
        return obs, fresh, perception

    def _current(self, name: str, readings: dict[str, np.ndarray]) -> np.ndarray:
        """The latest delivered reading, as a ROS subscriber holds it; before any, no return."""
        last = self._last[name]
        if last is not None:
            return last.value
        return np.full_like(readings[name], np.nan)

    def _info(self, fresh, *, collision, in_contact, docked, perception) -> dict[str, Any]:
        """Flat and numeric, so a vector env merges it cheaply."""
        x, y, yaw = self.world.pose()
        battery = self.world.battery_reading()
        dock = self.world.dock_pose(self._rng)
        return {
            "pose": np.array([x, y, yaw]),
            "collision": bool(collision),
            "in_contact": bool(in_contact),
            "collisions": self.world.collisions,
            "coverage": self._coverage.coverage,
            "seen": self._coverage.seen_fraction,
            "steps": self._steps,
            "docked": bool(docked),
            "battery": battery.percentage,
            "battery_status": battery.power_supply_status,
            "dock_seen": dock is not None,
            "dock_pose": np.array(dock if dock is not None else (0.0, 0.0, 0.0)),  # valid if dock_seen
            "sensor_fresh": np.array([fresh["depth"], fresh["ir"], fresh["battery"]]),
            "nearest": float(perception.ranges.min()),
            "map_family": self._grid.family.value,
            "map_seed": self._grid.seed,
        }
