"""Robot motion, contacts, battery and charging in the pybullet world."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hil_sim.world.battery import (
    STATUS_CHARGING,
    STATUS_DISCHARGING,
    STATUS_FULL,
    BatteryState,
    battery_reading,
    battery_step,
    initial_battery,
)
from hil_sim.world.config import BatteryConfig, ConfigError, RobotConfig, WorldConfig
from hil_sim.world.physics import World
from tests.worlds import box_room, east_face


@pytest.fixture()
def world():
    w = World(WorldConfig(), box_room())
    yield w
    w.close()


def test_forward_and_turn_follow_the_action_velocities(world):
    cfg = world.config
    x0, y0, _ = world.pose()
    linear, angular = cfg.robot.action_velocities()[2]
    world.step(linear, angular)
    x1, y1, yaw1 = world.pose()
    assert x1 - x0 == pytest.approx(linear * cfg.control_period_s, abs=1e-3)
    assert y1 == pytest.approx(y0, abs=1e-6) and yaw1 == pytest.approx(0.0, abs=1e-6)
    left = cfg.robot.action_velocities()[0]
    world.step(*left)
    assert world.pose()[2] == pytest.approx(cfg.robot.angular_speed * cfg.control_period_s, abs=1e-3)
    assert world.pose()[0] == pytest.approx(x1, abs=1e-6), "turning is in place"


def test_driving_into_a_wall_is_one_collision_and_no_penetration(world):
    grid, radius = world.grid, world.config.robot.radius
    face = east_face(grid)
    world.reset_robot((face - radius - 0.3, grid.height_m / 2, 0.0))
    outcomes = [world.step(0.25, 0.0) for _ in range(20)]
    contact_steps = [k for k, o in enumerate(outcomes) if o.in_contact]
    assert contact_steps, "the robot must touch the wall"
    first = contact_steps[0]
    assert outcomes[first].new_collision and not any(o.new_collision for o in outcomes[first + 1:])
    assert world.collisions == 1
    assert world.pose()[0] <= face - radius + 3e-3, "at most one physics step of penetration"
    world.step(-0.25, 0.0)  # back off: contact ends
    world.step(-0.25, 0.0)
    assert not world.step(-0.25, 0.0).in_contact
    for _ in range(5):
        world.step(0.25, 0.0)
    assert world.collisions == 2, "touching again is a second distinct collision"


def test_two_worlds_in_one_process_are_independent():
    a, b = World(WorldConfig(), box_room()), World(WorldConfig(), box_room(width_cells=30))
    try:
        assert a.client != b.client
        a.step(0.25, 0.0)
        assert b.pose()[0] == pytest.approx(b.grid.start[0])
    finally:
        a.close()
        b.close()


def test_impossible_start_pose_is_refused_at_construction():
    with pytest.raises(ConfigError, match="start pose"):
        World(WorldConfig(start_pose=(0.1, 0.1, 0.0)), box_room())
    with pytest.raises(ConfigError, match="start pose"):
        World(WorldConfig(start_pose=(50.0, 2.0, 0.0)), box_room())


def test_non_finite_command_is_refused(world):
    with pytest.raises(ValueError, match="finite"):
        world.step(float("nan"), 0.0)


def test_battery_drains_faster_when_moving_and_reports_batterystate_fields():
    cfg = BatteryConfig()
    s0 = initial_battery(cfg)
    idle = battery_step(s0, cfg, 60.0, 0.0, 0.0, on_charger=False)
    moving = battery_step(s0, cfg, 60.0, 0.25, 0.0, on_charger=False)
    assert moving.energy_wh < idle.energy_wh < s0.energy_wh
    assert s0.energy_wh - idle.energy_wh == pytest.approx(cfg.idle_power_w / 60.0)
    reading = battery_reading(moving, cfg)
    assert 0.0 < reading.percentage < 1.0
    assert reading.current < 0.0 and reading.power_supply_status == STATUS_DISCHARGING
    assert cfg.voltage_empty < reading.voltage < cfg.voltage_full


def test_battery_charges_on_the_dock_until_full():
    cfg = BatteryConfig(initial_fraction=0.2)
    s = initial_battery(cfg)
    s = battery_step(s, cfg, 1.0, 0.0, 0.0, on_charger=True)
    r = battery_reading(s, cfg)
    assert r.power_supply_status == STATUS_CHARGING and r.current > 0.0
    s = battery_step(s, cfg, 10 * 3600.0, 0.0, 0.0, on_charger=True)
    assert battery_reading(s, cfg).percentage == 1.0
    assert battery_reading(s, cfg).power_supply_status == STATUS_FULL
    empty = battery_step(BatteryState(0.001), cfg, 3600.0, 0.25, 0.0, on_charger=False)
    assert empty.energy_wh == 0.0


def test_docking_pose_charges_the_world_battery():
    cfg = replace(WorldConfig(), battery=BatteryConfig(initial_fraction=0.5))
    world = World(cfg, box_room())
    try:
        dock = world.grid.dock
        radius = cfg.robot.radius
        world.reset_robot((dock.x + radius + 0.02, dock.y, math.pi))
        assert world.docked()
        before = world.battery_reading().percentage
        outcome = world.step(0.0, 0.0)
        assert outcome.docked and not outcome.in_contact
        assert world.battery_reading().percentage > before
        world.reset_robot((dock.x + radius + 0.02, dock.y, math.pi - math.radians(20)))
        assert not world.docked(), "20 degrees off is outside the 10 degree tolerance"
    finally:
        world.close()


def test_bad_robot_and_rate_values_are_named():
    for kwargs, needle in [({"radius": -1.0}, "radius"), ({"linear_speed": float("inf")}, "linear_speed")]:
        with pytest.raises(ConfigError, match=needle):
            RobotConfig(**kwargs)
    with pytest.raises(ConfigError, match="control_period_s"):
        WorldConfig(control_period_s=-0.2)
    with pytest.raises(ConfigError, match="family"):
        WorldConfig(family="castle")
    rng = np.random.default_rng(0)
    assert rng is not None
