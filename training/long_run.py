"""`mmqn eval --long-run`: the shipped controller left alone for a long time on each map.

The short evaluation (training/eval_policies.py) drives a policy's discrete actions; this one
drives controller.core.Controller itself, as the robot runs it: its shield and near-field and
contact memory, its bumper back-off, its turn commitment, the velocity commands it gives. Each
map runs `steps` control periods (3,600: 12 simulated minutes) with the battery held full. Every
distinct contact is kept with its time and where on the map the body touched, so a collision
loop (the same edge hit again and again) shows as contacts at one place within a minute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.perception.readings import BatteryReading, BumperReading, DepthReading, RangeReading, Readings
from controller.policy.contract import declared_metadata
from controller.policy.onnx_policy import QPolicy
from hil_sim.world.env import ALL_FAMILIES, EnvConfig, ExplorationEnv
from hil_sim.world.maps import HELDOUT_SEEDS
from hil_sim.world.odometry import OdomDrift, OdomDriftConfig


@dataclass(frozen=True)
class LongRunConfig:
    steps: int = 3_600                       # control periods per map (0.2 s each)
    maps_per_family: int = 4
    families: tuple[str, ...] = ALL_FAMILIES
    map_seeds: range = HELDOUT_SEEDS         # the i-th map of every family is map_seeds[i]
    same_place_m: float = 0.3                # two contacts this close are at the same place
    repeat_window_s: float = 60.0            # ... and a repeat when within this many seconds
    seed: int = 0

    def __post_init__(self) -> None:
        if self.steps < 1 or self.maps_per_family < 1:
            raise ValueError(f"steps = {self.steps}, maps_per_family = {self.maps_per_family}: expected >= 1")
        if self.maps_per_family > len(self.map_seeds):
            raise ValueError(f"maps_per_family = {self.maps_per_family}: expected <= {len(self.map_seeds)} "
                             "(the map seeds)")
        bad = [f for f in self.families if f not in ALL_FAMILIES]
        if bad or not self.families:
            raise ValueError(f"families = {list(self.families)}: expected some of {list(ALL_FAMILIES)}")


@dataclass(frozen=True)
class Contact:
    t: float                 # simulated seconds since the start
    x: float                 # where the body touched, map frame (m)
    y: float


@dataclass(frozen=True)
class MapRun:
    family: str
    map_seed: int
    steps: int
    coverage: float
    contacts: tuple[Contact, ...] = field(default_factory=tuple)
    vetoes: int = 0

    @property
    def contacts_per_1000(self) -> float:
        return 1000.0 * len(self.contacts) / self.steps

    def repeats(self, same_place_m: float, window_s: float) -> int:
        """Contacts that follow an earlier one at the same place within `window_s` seconds."""
        return sum(1 for k, c in enumerate(self.contacts)
                   if any(c.t - e.t <= window_s and math.hypot(c.x - e.x, c.y - e.y) <= same_place_m
                          for e in self.contacts[:k]))

    def row(self, cfg: LongRunConfig) -> dict:
        return {"family": self.family, "map_seed": self.map_seed, "steps": self.steps,
                "coverage": self.coverage, "contacts": len(self.contacts),
                "contacts_per_1000": self.contacts_per_1000,
                "repeats_within_window": self.repeats(cfg.same_place_m, cfg.repeat_window_s),
                "vetoes": self.vetoes,
                "contact_list": [[round(c.t, 1), round(c.x, 2), round(c.y, 2)] for c in self.contacts]}


def drive(world: Any, controller: Controller, steps: int, rng: np.random.Generator,
          coverage: Any = None, odom: OdomDrift | None = None) -> tuple[Contact, ...]:
    """Close the loop for `steps` control periods: the world's sensors (battery held full) into
    Controller.step, its velocity command into the world. The distinct contacts, with where the
    body touched. `world`: a hil_sim.world.physics.World; `coverage`: a CoverageTracker or None;
    `odom`: the drift model whose odometry readings to add (a model with a place input), or None."""
    contacts = []
    for _ in range(steps):
        t = world.time
        readings = Readings(DepthReading(world.depth(rng), t), RangeReading(world.ir(rng), t),
                            BatteryReading(1.0, False, -1.0, t), None, BumperReading(world.bumper, t),
                            None if odom is None else odom.reading(t, world.pose()))
        command = controller.step(readings, t)
        outcome = world.step(command.linear, command.angular)
        x, y, _ = world.pose()
        if coverage is not None:
            coverage.visit(x, y)
        if outcome.new_collision:
            cx, cy = world.contact_point() or (x, y)
            contacts.append(Contact(world.time, cx, cy))
    return tuple(contacts)


def run_map(model: Path, family: str, map_seed: int, cfg: LongRunConfig,
            config: ControllerConfig | None = None) -> MapRun:
    """The controller on one map for cfg.steps control periods, from the env's seeded start."""
    config = config or ControllerConfig(place_input=declared_metadata(model).place)
    policy = QPolicy.load(model, config.expected_contract())
    env = ExplorationEnv(EnvConfig(families=(family,), map_seeds=range(map_seed, map_seed + 1),
                                   max_episode_steps=cfg.steps))
    try:
        env.reset(seed=cfg.seed + map_seed, options={"family": family, "map_seed": map_seed})
        controller = Controller(config, policy, np.random.default_rng(cfg.seed + map_seed + 1), env.world.time)
        odom = None if config.place_input is None else OdomDrift(OdomDriftConfig(), env.world.pose(), env.world.time,
                                                                 np.random.default_rng(cfg.seed + map_seed + 2))
        contacts = drive(env.world, controller, cfg.steps, np.random.default_rng(cfg.seed + map_seed), env.coverage,
                         odom)
        return MapRun(family, map_seed, cfg.steps, env.coverage.coverage, contacts, controller.vetoes)
    finally:
        env.close()


def long_run(model: Path, cfg: LongRunConfig, progress: bool = True) -> list[MapRun]:
    from tqdm import tqdm

    jobs = [(family, cfg.map_seeds[i]) for i in range(cfg.maps_per_family) for family in cfg.families]
    return [run_map(model, family, seed, cfg)
            for family, seed in tqdm(jobs, disable=not progress, unit="map", desc="long run")]


def summary(runs: list[MapRun], cfg: LongRunConfig) -> dict:
    steps = sum(r.steps for r in runs)
    contacts = sum(len(r.contacts) for r in runs)
    worst = max(runs, key=lambda r: (r.contacts_per_1000, r.repeats(cfg.same_place_m, cfg.repeat_window_s)))
    return {"maps": len(runs), "steps": steps, "contacts": contacts,
            "contacts_per_1000": 1000.0 * contacts / steps,
            "repeats_within_window": sum(r.repeats(cfg.same_place_m, cfg.repeat_window_s) for r in runs),
            "coverage": float(np.mean([r.coverage for r in runs])),
            "worst": {"family": worst.family, "map_seed": worst.map_seed,
                      "contacts_per_1000": worst.contacts_per_1000,
                      "repeats_within_window": worst.repeats(cfg.same_place_m, cfg.repeat_window_s)}}
