"""The reward of docs/design.md §1, in one place; the values are argued in docs/reward.md."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from controller.actions import FORWARD


@dataclass(frozen=True)
class RewardConfig:
    obstacle_distance: float = 0.5   # the paper: negative when an obstacle is closer than 0.5 m
    obstacle_penalty: float = -1.0
    collision_penalty: float = -2.0  # touching is worse than being close
    turn_penalty: float = -0.1       # small negative for a turn, so spinning never pays
    forward_reward: float = 0.2      # small positive for forward into free space
    # The perception columns whose nearest range counts against obstacle_distance (end
    # exclusive): (0, 80) is the whole view; (20, 60), the centre IR's section, is "ahead"
    # (docs/reward.md: the paper does not say in which direction "closer than 0.5 m" is).
    proximity_columns: tuple[int, int] = (0, 80)
    # Outside proximity_columns, closer than this is penalised too (0: never). 0.35 m at the
    # view's edge (29 deg off axis) is a 0.17 m lateral offset: the body's radius, so what
    # driving on would clip.
    side_distance: float = 0.0
    # Per map cell (0.25 m) the footprint touches for the first time in the episode (0: the
    # paper's reward). Simulation only: the robot keeps no map, so online learning on the robot
    # runs with 0 whatever the model was trained with (docs/reward.md).
    new_cell_reward: float = 0.0
    # Paid on arriving in a cell of the place memory (controller/navigation/visits.py) by how new it
    # is to that memory: visit_reward * max(0, 1 - w), w the cell's faded visit weight before this
    # step's visit (0 for ground the memory has not seen). Markov for a policy fed the memory's
    # crop, whose centre shows w; computed from odometry, so the robot's learner pays it too
    # (docs/reward.md, "Paying for new ground"). 0: none. Needs a model with a place input.
    visit_reward: float = 0.0

    def __post_init__(self) -> None:
        for name in ("obstacle_penalty", "collision_penalty", "turn_penalty"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value <= 0):
                raise ValueError(f"RewardConfig.{name} = {value!r}: expected a finite number <= 0")
        if not (np.isfinite(self.forward_reward) and self.forward_reward >= 0):
            raise ValueError(f"RewardConfig.forward_reward = {self.forward_reward!r}: expected a finite number >= 0")
        if not (np.isfinite(self.obstacle_distance) and self.obstacle_distance > 0):
            raise ValueError(
                f"RewardConfig.obstacle_distance = {self.obstacle_distance!r}: expected a finite number > 0"
            )
        if not (np.isfinite(self.new_cell_reward) and self.new_cell_reward >= 0):
            raise ValueError(f"RewardConfig.new_cell_reward = {self.new_cell_reward!r}: expected a finite number >= 0")
        if not (np.isfinite(self.visit_reward) and self.visit_reward >= 0):
            raise ValueError(f"RewardConfig.visit_reward = {self.visit_reward!r}: expected a finite number >= 0")
        c = self.proximity_columns
        if not (isinstance(c, tuple) and len(c) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in c)
                and 0 <= c[0] < c[1]):
            raise ValueError(f"RewardConfig.proximity_columns = {c!r}: expected two column indices (start, end), "
                             "0 <= start < end")
        if not (np.isfinite(self.side_distance) and 0.0 <= self.side_distance <= self.obstacle_distance):
            raise ValueError(f"RewardConfig.side_distance = {self.side_distance!r}: expected metres in "
                             f"[0, obstacle_distance = {self.obstacle_distance}]")


def trained_reward(training_config: str) -> RewardConfig:
    """The reward a model was trained with, from its metadata's training config (JSON), for
    learning on the robot: where "closer than 0.5 m" looks, and the visit reward (the robot
    keeps the place memory it is computed from). new_cell_reward is left out (it needs the
    true map); a config from before these fields, or without them, is the default."""
    try:
        raw = json.loads(training_config)
    except ValueError:
        raw = None
    if not isinstance(raw, dict):
        return RewardConfig()
    columns = raw.get("proximity_columns", [0, 80])
    try:
        return RewardConfig(proximity_columns=(int(columns[0]), int(columns[1])),
                            side_distance=float(raw.get("side_distance", 0.0)),
                            visit_reward=float(raw.get("visit_reward", 0.0)))
    except (TypeError, ValueError, IndexError, KeyError) as err:
        raise ValueError(f"the model's training config: proximity_columns = {columns!r}, side_distance = "
                         f"{raw.get('side_distance')!r}, visit_reward = {raw.get('visit_reward')!r}: {err}") from None


def nearest_obstacle(ranges: np.ndarray, cfg: RewardConfig) -> float:
    """The distance reward() compares with obstacle_distance: the nearest fused range over
    cfg.proximity_columns and, with a side_distance, the other columns' ranges scaled by
    obstacle_distance / side_distance (so one comparison applies each threshold exactly)."""
    c0, c1 = cfg.proximity_columns
    if c1 > len(ranges):
        raise ValueError(f"RewardConfig.proximity_columns = {cfg.proximity_columns!r}: expected an end <= "
                         f"{len(ranges)}, the perception's columns")
    nearest = float(ranges[c0:c1].min())
    if cfg.side_distance > 0.0 and (c0 > 0 or c1 < len(ranges)):
        side = min(float(ranges[:c0].min(initial=np.inf)), float(ranges[c1:].min(initial=np.inf)))
        nearest = min(nearest, side * (cfg.obstacle_distance / cfg.side_distance))
    return nearest


def visit_bonus(weight_before: float | None, cfg: RewardConfig) -> float:
    """The visit reward for arriving in a cell whose faded weight was `weight_before` (None: no
    place memory this step, e.g. odometry lost: no bonus)."""
    if weight_before is None or cfg.visit_reward == 0.0:
        return 0.0
    return cfg.visit_reward * max(0.0, 1.0 - float(weight_before))


def reward(action: int, nearest: float, collision: bool, cfg: RewardConfig, new_cells: int = 0,
           visit_weight: float | None = None) -> float:
    """Reward for taking `action` and arriving where the nearest fused range is `nearest` m,
    the footprint touching `new_cells` map cells for the first time, in a place-memory cell of
    weight `visit_weight` before this visit (a contact earns neither novelty)."""
    if collision:
        return cfg.collision_penalty
    novelty = cfg.new_cell_reward * new_cells + visit_bonus(visit_weight, cfg)
    if nearest < cfg.obstacle_distance:
        return cfg.obstacle_penalty + novelty
    if action == FORWARD:
        return cfg.forward_reward + novelty
    return cfg.turn_penalty + novelty
