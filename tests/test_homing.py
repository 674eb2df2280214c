"""Homing in process: the pybullet World and the real Controller, odometry drifted by the
stand-in's model (hil_sim/world/odometry.py), the robot started on the map's own dock, sent home
from another room. Fast versions of the HIL tests in tests/test_hil_docking.py; the validation
maps only (training seeds), never the held-out ones the trials report."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.mission.modes import Mode
from controller.perception.readings import (
    BatteryReading,
    BumperReading,
    DepthReading,
    DockReading,
    OdomReading,
    RangeReading,
    Readings,
)
from controller.policy.onnx_policy import QPolicy
from hil_sim.world.config import WorldConfig
from hil_sim.world.dock_site import in_line_of_sight
from hil_sim.world.maps import generate_map
from hil_sim.world.odometry import OdomDrift, OdomDriftConfig
from hil_sim.world.physics import World

REPO_MODEL = Path(__file__).resolve().parent.parent / "models" / "mmqn.onnx"
BUDGET_S = 300.0          # sim seconds from the send-home fraction 0.18 to battery_critical 0.10


@dataclass
class Trip:
    outcome: str = "timeout"
    sent_at: float | None = None
    reasons: list[str] = field(default_factory=list)
    transitions: list[str] = field(default_factory=list)
    collisions: int = 0
    fallbacks: set[str] = field(default_factory=set)


def trip(family: str, map_seed: int, seed: int, far_m: float = 5.0, freeze_after_s: float | None = None,
         restart_after_s: float | None = None, reset_on_restart: bool = False) -> Trip:
    """Start docked, explore until `far_m` from the dock and out of its sight, then the battery
    falls to 0.18 and drains to the critical 0.10 in BUDGET_S. `freeze_after_s` into the seek
    the odometry freezes (the same pose, fresh stamps); `restart_after_s` into it the controller
    is rebuilt from its checkpoint state (a restart), `reset_on_restart` with the base driver's
    odometry starting again at the origin."""
    wc = WorldConfig(family=family)
    grid = generate_map(family, map_seed, wc.map)
    d, r = grid.dock, wc.robot.radius
    start = (d.x + (r + 0.005) * math.cos(d.yaw), d.y + (r + 0.005) * math.sin(d.yaw), d.yaw + math.pi)
    rng = np.random.default_rng(seed)
    config = ControllerConfig()
    policy = QPolicy.load(str(REPO_MODEL), config.expected_contract())
    out = Trip()
    with World(wc, grid) as world:
        world.reset_robot(start)
        odom = OdomDrift(OdomDriftConfig(), world.pose(), world.time, np.random.default_rng([seed, 1]))
        c = Controller(config, policy, np.random.default_rng(seed), world.time)
        battery, t0, frozen = 0.96, world.time, None
        while world.time - t0 < BUDGET_S * 3:
            t = world.time
            x, y, yaw = world.pose()
            pose = odom.advance(t, (x, y, yaw))
            seek_s = None if out.sent_at is None else t - out.sent_at
            if freeze_after_s is not None and seek_s is not None and seek_s >= freeze_after_s:
                frozen = frozen or pose
                pose = frozen
            if restart_after_s is not None and seek_s is not None and seek_s >= restart_after_s:
                restart_after_s = None
                arrays, meta = c.get_state()
                c = Controller(config, policy, np.random.default_rng(seed + 1), t)
                c.set_state(arrays, meta, exact=False)
                if reset_on_restart:
                    odom.reset()
                    pose = odom.pose
            charging = world.docked()
            seen = world.dock_pose(rng)
            readings = Readings(DepthReading(world.depth(rng), t), RangeReading(world.ir(rng), t),
                                BatteryReading(battery, charging, 1.0 if charging else -1.0, t),
                                None if seen is None else DockReading(*seen, t), BumperReading(world.bumper, t),
                                OdomReading(*pose, odom.linear, odom.angular, t))
            command = c.step(readings, t)
            out.reasons.append(command.reason)
            if command.transition is not None:
                out.transitions.append(f"{command.transition.target.value}: {command.transition.reason}")
            if command.mode is Mode.SEEKING_DOCK and c.place.fallback:
                out.fallbacks.add(c.place.fallback)
            far = math.hypot(x - d.x, y - d.y) >= far_m and not in_line_of_sight(grid, (x, y), (d.x, d.y))
            if out.sent_at is None and command.mode is Mode.EXPLORING and t - t0 > 10.0 and far:
                out.sent_at, battery = t, 0.18
            if out.sent_at is not None:
                battery = min(1.0, battery + 0.002) if charging else battery - 0.08 / BUDGET_S * 0.2
                if command.mode in (Mode.CHARGING, Mode.HUMAN_ASSIST):
                    out.outcome = command.mode.value
                    break
            world.step(command.linear, command.angular)
        out.collisions = c.collisions
    return out


@pytest.mark.parametrize("family", ["rooms", "dead_ends", "paper"])
def test_sent_home_from_another_room_the_robot_docks_along_its_trail(family):
    t = trip(family, 9970, seed=0)
    assert t.sent_at is not None, "the robot never got far from the dock"
    assert t.outcome == "CHARGING", t.transitions
    assert any(r.startswith("homing:") for r in t.reasons), "it went home along the trail"
    assert t.collisions == 0


def test_odometry_freezing_mid_seek_falls_back_to_exploring_and_never_drives_blind():
    t = trip("rooms", 9970, seed=0, freeze_after_s=5.0)
    assert t.sent_at is not None
    assert any("odometry frozen" in f for f in t.fallbacks), t.fallbacks
    assert t.outcome in ("CHARGING", "HUMAN_ASSIST"), t.transitions
    if t.outcome == "HUMAN_ASSIST":
        assert "while exploring for the dock (place memory unreliable: odometry frozen" in t.transitions[-1]
    assert t.collisions == 0


def test_a_controller_restarted_mid_way_home_still_gets_home():
    t = trip("rooms", 9970, seed=0, restart_after_s=15.0)
    assert t.outcome == "CHARGING", t.transitions
    assert not t.fallbacks, "the restored memory held: odometry continued the trail"


def test_after_a_restart_with_odometry_back_at_the_origin_the_trail_is_not_trusted():
    t = trip("rooms", 9970, seed=0, restart_after_s=15.0, reset_on_restart=True)
    assert any("after the restart odometry is" in f for f in t.fallbacks), t.fallbacks
    assert t.collisions == 0
