"""The place memory's cost per control step (docs/design.md §8: <= 50 us p50 at 80 x 60, beside
the step without it): the same controller step with odometry coming in and the trail kept
(exploring), and with SEEKING_DOCK homing along a 400-crumb trail, each against the step with
no odometry. All are stepped in one loop, in an order that rotates each iteration, and each p50
is the median of the differences within an iteration, so a pair always shares the machine's
moment. Homing plans (chooses its target on the depth points) once in each plan_every_s, so its
mean is reported beside its p50.

The place input (issue 16; the same budget): a model of the same layers declaring a 9 x 9 visits
crop, with zero weights on it (the same actions), driven along the exploring path, against a
frames-only model of the same weights on that path, in a session of its own: the visit memory's
visit and crop and the 81 more inputs of the first layer. Its own session, because the other
rows' controllers share one: a model stepped right after another controller stepped the same
session finds its weights in the cache, one with a session of its own (1 MB of weights) finds
them evicted by the steps between, and against the shared session that cold cache was most of
the figure. The budgeted figure steps each of the two on its own, in blocks of BLOCK steps that
take turns (as controller.step's own row steps one controller, and as the robot does), the
difference of the blocks' medians; the same two stepped in the rotating loop, every step after
four other controllers' (a cold cache), are reported beside it."""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.random_model import PAPER_LAYERS, random_weights
from bench.report import Result, result
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.mission.modes import Mode, initial_mode_state
from controller.navigation.config import NavigationConfig
from controller.navigation.odometry import Pose
from controller.perception.readings import BatteryReading, DepthReading, OdomReading, RangeReading, Readings
from controller.policy.model_file import build_metadata, build_q_network, save_model
from controller.policy.onnx_policy import QPolicy
from controller.policy.place_input import PlaceInput

TRAIL_CRUMBS = 400
CIRCLE_M = 5.0
BLOCK = 25   # steps of one controller in a row, in the place input's blocks


def _readings(frame: np.ndarray, t: float, pose: Pose | None) -> Readings:
    ir = np.array([np.inf, 1.2, np.inf], dtype=np.float32)
    odom = None if pose is None else OdomReading(pose.x, pose.y, pose.yaw, 0.25, 0.0, t)
    return Readings(DepthReading(frame, t), RangeReading(ir, t), BatteryReading(0.9, False, -1.0, t), odom=odom)


def _circling(k: int) -> Pose:
    """5 cm a step round a 5 m radius: a loop cut once a lap (628 steps), and never a step the
    odometry checks would take for a jump (a spiral's steps outgrew them after ~470 steps)."""
    s = 0.05 * k / CIRCLE_M
    return Pose(CIRCLE_M * math.sin(s), CIRCLE_M * (1.0 - math.cos(s)), s)


def _homing_controller(config: ControllerConfig, policy: QPolicy) -> Controller:
    """SEEKING_DOCK with a reliable memory: docked at the origin, a 400-crumb zigzag trail out."""
    c = Controller(config, policy, np.random.default_rng(0), 0.0)
    memory = c.place.memory
    memory.anchor(Pose(0.0, 0.0, math.pi), c.place.odom.breaks)
    for k in range(1, TRAIL_CRUMBS):
        memory.moved(Pose(0.2 * k, 0.5 * math.sin(0.05 * k), 0.0), c.place.odom.breaks)
    c.mode_state = initial_mode_state(0.0, Mode.SEEKING_DOCK)
    return c


def _own_model(config: ControllerConfig, layers: tuple[int, ...], place: bool) -> tuple[ControllerConfig, QPolicy]:
    """The bench's random model (write_random_model's seed 0) in a session of its own, and the
    config that feeds it; with `place`, a 9 x 9 place input whose first-layer weights are 0: the
    same Q-values, so the same actions and the same work in every other part of the step as the
    frames-only one; what differs is the place feed and the 81 more inputs the first layer
    multiplies."""
    placed = dataclasses.replace(config, place_input=PlaceInput()) if place else config
    contract = placed.expected_contract()
    weights = random_weights(config.expected_contract().width, layers, seed=0)
    if place:
        (w1, b1), *rest = weights
        weights = [(np.concatenate([w1, np.zeros((w1.shape[0], PlaceInput().width), np.float32)], axis=1), b1),
                   *rest]
    metadata = build_metadata(weights, contract, training_config=json.dumps({"bench": True}),
                              action_velocities=placed.action_velocities(), rng=np.random.default_rng(0))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.onnx"
        save_model(build_q_network(weights, metadata), path)
        return placed, QPolicy.load(path, contract)


def _blocked(controllers: dict[str, Controller], frames: list[np.ndarray], period: float,
             blocks: int) -> dict[str, list[float]]:
    """Each controller stepped BLOCK times in a row along the exploring path, as the robot steps
    its one controller, the two taking turns block by block (which goes first alternates): each
    block's median step, the first pair of blocks left out (warm-up)."""
    names = list(controllers)
    medians: dict[str, list[float]] = {name: [] for name in names}
    steps = dict.fromkeys(names, 0)
    for b in range(blocks + 1):
        for name in names if b % 2 == 0 else names[::-1]:
            c, times = controllers[name], []
            for _ in range(BLOCK):
                k = steps[name]
                steps[name] += 1
                t = (k + 1) * period
                readings = _readings(frames[k % 8], t, _circling(k))
                start = time.perf_counter()
                c.step(readings, t)
                times.append(time.perf_counter() - start)
            if b > 0:
                medians[name].append(float(np.median(times)))
    return medians


def run(policy: QPolicy, config: ControllerConfig, n: int, rng: np.random.Generator,
        layers: tuple[int, ...] = PAPER_LAYERS) -> list[Result]:
    """`layers`: the hidden layers of `policy`, which the place input's model copies."""
    # A wall from 0.8 m on the left to 3 m on the right: near points for homing to keep.
    wall = np.broadcast_to(np.linspace(0.8, 3.0, 80, dtype=np.float32), (60, 80))
    frames = [np.clip(wall + rng.normal(0, 0.02, (60, 80)).astype(np.float32), 0.6, 4.5) for _ in range(8)]
    period = config.control_period_s
    # Homing must not give up during the measurement (it would fall back to exploring).
    seeking_config = dataclasses.replace(config, navigation=NavigationConfig(progress_timeout_s=1e9))
    models = {"place input": _own_model(config, layers, place=True),
              "frames only": _own_model(config, layers, place=False)}
    runs = {"without": Controller(config, policy, np.random.default_rng(0), 0.0),
            "exploring": Controller(config, policy, np.random.default_rng(0), 0.0),
            "homing": _homing_controller(seeking_config, policy),
            **{name: Controller(*own, np.random.default_rng(0), 0.0) for name, own in models.items()}}
    # The same two sessions, in controllers of their own (their own visits and clock), stepped in blocks first.
    alone = {name: Controller(*own, np.random.default_rng(0), 0.0) for name, own in models.items()}
    blocked = _blocked(alone, frames, period, max(4, n // BLOCK))
    fed = alone["place input"].place_feed
    assert fed is not None and fed.state == "fed", "the place input's blocks must feed the crop"
    samples: dict[str, list[float]] = {k: [] for k in runs}
    names = list(runs)
    for k in range(n + 20):
        t = (k + 1) * period
        # Each controller follows each other equally often: a step right after homing's planning
        # runs on a colder cache, and with a fixed order only one of them would always pay for it.
        for name in names[k % len(names):] + names[:k % len(names)]:
            c = runs[name]
            if name == "without":
                pose = None
            elif name in ("exploring", "place input", "frames only"):   # driving on: a crumb every 4th step
                pose = _circling(k)
            else:                          # part-way home on the trail, looking along it, moving 2 cm a step
                pose = Pose(0.2 * (TRAIL_CRUMBS - 50) - 0.02 * (k % 2), 0.0, math.pi)   # (still odometry: frozen)
            readings = _readings(frames[k % 8], t, pose)
            start = time.perf_counter()
            c.step(readings, t)
            if k >= 20:
                samples[name].append(time.perf_counter() - start)
    assert runs["homing"].place.homing is not None, "the homing bench must measure homing"
    feed = runs["place input"].place_feed
    assert feed is not None and feed.state == "fed", "the place input bench must feed the crop"
    us = 1e6
    base = float(np.median(samples["without"])) * us

    def added(name: str, beside: str) -> float:
        """The median of the step-by-step differences: each pair ran within one loop iteration, on
        the same moment of this machine, which a difference of two medians does not share."""
        return float(np.median(np.subtract(samples[name], samples[beside]))) * us
    out = [result(f"place memory, {name}, per step p50", added(name, "without"), "us",
                  "controller.step 80x60 p50 without odometry", base, "<= 50")
           for name in ("exploring", "homing")]
    # Homing chooses its target once in each plan_every_s: the p50 is a step that steers at the
    # chosen point; the mean carries the planning steps too (no budget: reported).
    mean_base = float(np.mean(samples["without"])) * us
    frames_alone = float(np.median(blocked["frames only"])) * us
    out.append(result("place input 9x9, per step p50", float(np.median(np.subtract(
        blocked["place input"], blocked["frames only"]))) * us, "us",
        f"controller.step 80x60 p50 with odometry, frames only, blocks of {BLOCK}", frames_alone, "<= 50"))
    frames = float(np.median(samples["frames only"])) * us
    out.append(result("place input 9x9, cold cache, per step p50", added("place input", "frames only"), "us",
                      "controller.step 80x60 p50 with odometry, frames only, interleaved", frames, None))
    out.append(result("place memory, homing, per step mean", float(np.mean(samples["homing"])) * us - mean_base,
                      "us", "controller.step 80x60 mean without odometry", mean_base, None))
    return out
