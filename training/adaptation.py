"""Adaptation in the sim (the paper's Figure 9 right and Figure 10): online learning vs frozen.

The shipped model drives a held-out map it never saw, with movable boxes (absent from its
training maps) that jump to new places halfway through. Three arms, the same seeds, maps and
starts: `frozen` (greedy, ε = 0, as deployed), `frozen_eps` (the same weights with the online
arm's ε = 0.1: the price of exploring, without learning) and `online` (ε = 0.1 and the robot's
own learning runtime, controller/learning/runtime.py, in its deterministic mode). The world is the
gymnasium env (hil_sim/world/env.py) driven in-process through the same Controller as the robot;
the reward per step reported is the env's, the function training optimised (the model's own,
from its metadata).
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.actions import LEFT
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.learning.learning_core import OnlineConfig
from controller.learning.reward import RewardConfig, trained_reward
from controller.learning.runtime import OnlineRuntime
from controller.perception.readings import BatteryReading, DepthReading, RangeReading, Readings
from controller.policy.contract import check_model_file, declared_metadata
from controller.policy.model_file import read_weights
from controller.policy.onnx_policy import QPolicy
from controller.validation import write_atomic
from hil_sim.world.config import MovingObstacles, WorldConfig
from hil_sim.world.env import EnvConfig, ExplorationEnv, decode_ir
from hil_sim.world.grid import MapConfig
from hil_sim.world.maps import HELDOUT_SEEDS
from hil_sim.world.odometry import OdomDrift, OdomDriftConfig

ARMS = ("frozen", "frozen_eps", "online")
FAMILIES = ("rooms", "cluttered", "paper", "corridors", "dead_ends")


@dataclass(frozen=True)
class AdaptConfig:
    model: str = "models/mmqn.onnx"
    steps: int = 6000                 # per run: 20 min of robot time at 5 Hz
    seeds: tuple[int, ...] = (0, 1, 2)
    window: int = 500                 # steps per point of the curve
    movable_boxes: int = 8
    move_at: int | None = None        # None: halfway
    explore_epsilon: float = 0.1
    online: OnlineConfig = field(default_factory=OnlineConfig)

    def __post_init__(self) -> None:
        if self.steps < 2 * self.window or self.window < 1:
            raise ValueError(f"steps = {self.steps}, window = {self.window}: expected window >= 1 and "
                             "steps >= 2 windows")
        if not (0.0 <= self.explore_epsilon <= 1.0):
            raise ValueError(f"epsilon = {self.explore_epsilon!r}: expected a probability in [0, 1]")
        if not self.seeds or any(s < 0 or s >= len(HELDOUT_SEEDS) for s in self.seeds):
            raise ValueError(f"seeds = {self.seeds}: expected indices 0-{len(HELDOUT_SEEDS) - 1} of the held-out maps")

    @property
    def move_step(self) -> int:
        return self.steps // 2 if self.move_at is None else self.move_at


def env_for(seed: int, cfg: AdaptConfig,
            reward: RewardConfig = RewardConfig()) -> tuple[ExplorationEnv, dict[str, Any]]:
    """The held-out map of `seed`, its env paying `reward` (the one the model was trained with)."""
    family, map_seed = FAMILIES[seed % len(FAMILIES)], HELDOUT_SEEDS[seed]
    world = WorldConfig(map=MapConfig(movable_obstacles=cfg.movable_boxes),
                        moving=MovingObstacles(period_steps=cfg.move_step))
    env = ExplorationEnv(EnvConfig(world=world, families=(family,), map_seeds=range(map_seed, map_seed + 1),
                                   max_episode_steps=cfg.steps, reward=reward))
    return env, {"family": family, "map_seed": map_seed}


def readings_of(obs: dict[str, np.ndarray], t: float, ir_max: float) -> Readings:
    """The env's observation as the robot's sensors deliver it. The battery is held full: the
    experiment is about driving, not docking."""
    return Readings(DepthReading(obs["depth"], t), RangeReading(decode_ir(obs["ir"], ir_max), t),
                    BatteryReading(1.0, False, -1.0, t))


def run_arm(arm: str, seed: int, cfg: AdaptConfig) -> dict[str, Any]:
    """One run: per-step env reward, contacts, vetoes and forward share, and the runtime's counters."""
    if arm not in ARMS:
        raise ValueError(f"arm = {arm!r}: expected one of {ARMS}")
    learning = arm == "online"
    config = ControllerConfig(learning=learning, epsilon=None if learning else
                              (cfg.explore_epsilon if arm == "frozen_eps" else 0.0),
                              place_input=declared_metadata(cfg.model).place)
    contract = config.expected_contract()
    policy = QPolicy.load(cfg.model, contract)
    weights = read_weights(check_model_file(cfg.model, contract)[0])
    online = replace(cfg.online, seed=seed, epsilon=replace(cfg.online.epsilon, start=cfg.explore_epsilon,
                                                           end=cfg.explore_epsilon))
    env, where = env_for(seed, cfg, trained_reward(policy.metadata.training_config))
    ir_max = env.config.world.ir.max_range
    period = config.control_period_s
    started = time.perf_counter()
    try:
        obs, _ = env.reset(seed=seed)
        # a model with a place input is fed the odometry a Kobuki-class driver would publish
        odom = None if config.place_input is None else OdomDrift(OdomDriftConfig(), env.world.pose(), 0.0,
                                                                 np.random.default_rng(2000 + seed))
        controller = Controller(config, policy, np.random.default_rng(1000 + seed), 0.0)
        runtime = OnlineRuntime(online, config, policy, weights, synchronous=True)
        runtime.attach(controller)
        rows = np.zeros((cfg.steps, 5), dtype=np.float64)   # reward, new contact, vetoed, forward, in contact
        not_policy = 0
        for k in range(cfg.steps):
            readings = readings_of(obs, k * period, ir_max)
            if odom is not None:
                readings = replace(readings, odom=odom.reading(k * period, env.world.pose()))
            command = runtime.step(readings, k * period)
            action = command.action
            if action is None:      # never expected here (no faults, battery full): counted
                not_policy, action = not_policy + 1, LEFT
            obs, r, _, _, info = env.step(action)
            rows[k] = (r, info["collision"], command.vetoed, action == 2, info["in_contact"])
        counters = dict(runtime.core.counters)
        coverage = float(info["coverage"])
    finally:
        env.close()
    return {"arm": arm, "seed": seed, **where, "rows": rows, "counters": counters, "coverage": coverage,
            "not_policy_steps": not_policy, "seconds": time.perf_counter() - started,
            "model_id": runtime.controller.policy.model_id, "reason": runtime.core.reason}


def windows(rows: np.ndarray, window: int) -> dict[str, np.ndarray]:
    n = len(rows) // window
    w = rows[: n * window].reshape(n, window, rows.shape[1])
    return {"end_step": (np.arange(n) + 1) * window, "reward": w[:, :, 0].mean(axis=1),
            "contacts": w[:, :, 1].sum(axis=1), "vetoes": w[:, :, 2].sum(axis=1), "forward": w[:, :, 3].mean(axis=1)}


def summarise(runs: list[dict[str, Any]], cfg: AdaptConfig) -> dict[str, Any]:
    """Mean reward per step over phases: before the move, the first and last thirds after it."""
    move, steps = cfg.move_step, cfg.steps
    third = (steps - move) // 3
    phases = {"before_move": (0, move), "after_move_first_third": (move, move + third),
              "after_move_last_third": (steps - third, steps), "whole_run": (0, steps)}
    out: dict[str, Any] = {}
    for arm in ARMS:
        mine = [r for r in runs if r["arm"] == arm]
        if not mine:
            continue
        per = {name: [float(r["rows"][a:b, 0].mean()) for r in mine] for name, (a, b) in phases.items()}
        out[arm] = {name: {"mean": float(np.mean(v)), "per_seed": v} for name, v in per.items()}
        out[arm]["contacts_per_1000"] = float(np.mean([1000 * r["rows"][:, 1].sum() / steps for r in mine]))
        out[arm]["forward_share"] = float(np.mean([r["rows"][:, 3].mean() for r in mine]))
        out[arm]["coverage"] = float(np.mean([r["coverage"] for r in mine]))
        out[arm]["counters"] = [r["counters"] for r in mine]
    return out


def write_outputs(runs: list[dict[str, Any]], cfg: AdaptConfig, out: Path, command: str) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    fh = io.StringIO(newline="")   # every file written whole and renamed into place: never half a result
    writer = csv.writer(fh)
    writer.writerow(["arm", "seed", "family", "map_seed", "end_step", "reward_per_step", "contacts", "vetoes",
                     "forward_share"])
    for r in runs:
        w = windows(r["rows"], cfg.window)
        for i in range(len(w["end_step"])):
            writer.writerow([r["arm"], r["seed"], r["family"], r["map_seed"], int(w["end_step"][i]),
                             f"{w['reward'][i]:.5f}", int(w["contacts"][i]), int(w["vetoes"][i]),
                             f"{w['forward'][i]:.4f}"])
    summary = {"command": command, "config": {**asdict(replace(cfg, online=None)), "move_step": cfg.move_step,
                                              "online": cfg.online.summary()},
               "runs": [{k: v for k, v in r.items() if k != "rows"} for r in runs],
               "summary": summarise(runs, cfg)}
    write_atomic(out / "adaptation.csv", fh.getvalue())
    write_atomic(out / "adaptation.json", json.dumps(summary, indent=2) + "\n")
    plot(runs, cfg, out / "adaptation.png")
    return summary


def plot(runs: list[dict[str, Any]], cfg: AdaptConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2))
    axes = [fig.add_subplot(1, 2, k + 1) for k in range(2)]
    colours = {"frozen": "tab:blue", "frozen_eps": "tab:gray", "online": "tab:red"}
    for arm in ARMS:
        mine = [windows(r["rows"], cfg.window) for r in runs if r["arm"] == arm]
        if not mine:
            continue
        x = mine[0]["end_step"]
        for ax, key in zip(axes, ("reward", "contacts"), strict=False):
            values = np.array([w[key] for w in mine])
            mean = values.mean(axis=0)
            ax.plot(x, mean, "-o", ms=3, color=colours[arm], label=f"{arm} ({len(mine)} seeds)")
            if len(mine) > 1:
                half = 1.96 * values.std(axis=0, ddof=1) / np.sqrt(len(mine))
                ax.fill_between(x, mean - half, mean + half, color=colours[arm], alpha=0.15)
    for ax, label in zip(axes, ("env reward per step (window mean)", f"contacts per {cfg.window} steps"), strict=False):
        ax.axvline(cfg.move_step, color="k", ls="--", lw=1)
        ax.text(cfg.move_step, ax.get_ylim()[1], " boxes moved", va="top", fontsize=8)
        ax.set_xlabel("control steps (5 Hz) in a held-out map")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Online learning vs the frozen shipped model: {len(cfg.seeds)} held-out maps, "
                 f"{cfg.movable_boxes} boxes moved at step {cfg.move_step} (band: 95% CI over seeds)")
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110))


def run_all(cfg: AdaptConfig, out: Path, command: str, log: Any = print) -> dict[str, Any]:
    runs = []
    for seed in cfg.seeds:
        for arm in ARMS:
            result = run_arm(arm, seed, cfg)
            runs.append(result)
            log(f"seed {seed} {arm:10s} {result['family']:10s} reward/step {result['rows'][:, 0].mean():+.4f} "
                f"contacts {int(result['rows'][:, 1].sum())} ({result['seconds']:.0f} s) {result['counters']}")
            write_outputs(runs, cfg, out, command)   # partial results survive an interrupted run
    return write_outputs(runs, cfg, out, command)
