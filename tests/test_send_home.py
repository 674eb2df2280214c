"""Rooms and free paths (hil_sim/world/paths.py), the send-home event and its homing figures
(hil_sim/standin/send_home.py), the docked start, and the far trials' figures: no ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_sim.world.grid import MapError
from tests.worlds import box_room, two_rooms

R = 0.175                       # the robot's radius
CLEAR = R + 0.05                # paths.PATH_MARGIN_M beyond it


def _space(grid):
    from hil_sim.world.paths import FreeSpace, Rooms

    space = FreeSpace(grid, CLEAR)
    return space, Rooms(grid, space)


# -- rooms -----------------------------------------------------------------------------------


def test_a_doorway_splits_two_rooms_and_every_free_point_has_one():
    grid = two_rooms()
    _, rooms = _space(grid)
    assert rooms.count == 2
    west, east = rooms.core(2.0, 2.0), rooms.core(6.0, 2.0)
    assert west and east and west != east
    assert rooms.core(4.125, 2.125) == 0 and rooms.core(0.4, 2.0) == 0      # the doorway, along a wall
    # near a wall, or in the docked pose, a point is in the room on its side of the wall
    assert rooms.room(0.45, 3.5) == west and rooms.room(3.8, 0.4) == west and rooms.room(4.45, 0.4) == east
    assert rooms.room(grid.dock.x + R, grid.dock.y) == west
    assert rooms.room(4.125, 2.125) in (west, east)


def test_start_room_is_the_core_of_the_start():
    from hil_sim.world.dock_site import start_room

    in_room = start_room(two_rooms())
    assert in_room(2.0, 2.0) and in_room(3.5, 1.0)
    assert not in_room(6.0, 2.0) and not in_room(4.125, 2.125) and not in_room(0.3, 2.0)


# -- free paths -------------------------------------------------------------------------------


def test_the_shortest_free_path_goes_through_the_doorway_and_is_near_exact():
    from hil_sim.world.paths import path_length

    grid = two_rooms()
    space, rooms = _space(grid)
    field = space.paths_to(7.0, 2.125)
    assert field.distance(1.0, 2.125) == pytest.approx(6.0, abs=0.06)            # straight through the door
    # from the south-west, round the doorway's lower jamb: in the wall's span (x 4.0-4.25) the
    # centre keeps CLEAR off the jamb (y >= 1.975), so the line over those two points is a lower
    # bound; 16 moves stay within 3% of it
    low = math.hypot(3.0, 1.975 - 0.5) + 0.25 + math.hypot(2.75, 2.125 - 1.975)
    far = field.distance(1.0, 0.5)
    assert low - 0.05 <= far <= 1.03 * low
    path = field.path(1.0, 0.5)
    assert path_length(path) == pytest.approx(far, abs=0.06)
    assert tuple(path[0]) == (1.0, 0.5) and tuple(path[-1]) == (7.0, 2.125)
    in_wall = (path[:, 0] >= 4.0) & (path[:, 0] <= 4.25)
    assert in_wall.any() and np.all((path[in_wall, 1] >= 1.75 + CLEAR - 0.03) & (path[in_wall, 1] <= 2.5))
    assert rooms.doorways(path) == 1 and rooms.doorways(field.path(6.0, 3.5)) == 0


def test_a_closed_door_leaves_no_path_and_a_point_in_a_wall_snaps_out():
    grid = two_rooms(door_rows=(7, 7))      # no doorway
    space, rooms = _space(grid)
    field = space.paths_to(2.0, 2.0)
    assert field.distance(6.0, 2.0) == math.inf and len(field.path(6.0, 2.0)) == 0
    assert rooms.reachable_rooms(field) == {rooms.room(2.0, 2.0)}
    # inside the west wall: straight to the nearest free point (x 0.475), then along free space
    assert field.distance(0.1, 2.0) == pytest.approx(1.9, abs=0.08)
    with pytest.raises(MapError, match="expected finite map metres"):
        field.distance(math.nan, 1.0)


def test_a_box_room_is_one_room():
    grid = box_room()
    space, rooms = _space(grid)
    assert rooms.reachable_rooms(space.paths_to(3.0, 2.0)) == {1}


# -- the send-home event ----------------------------------------------------------------------


def test_send_home_fires_once_outside_the_dock_room_and_far_enough():
    from hil_sim.standin.send_home import SendHomeConfig, SendHomeTrigger

    grid = two_rooms()
    trigger = SendHomeTrigger(grid, R, SendHomeConfig(far_m=4.0))
    assert not trigger.one_room
    assert trigger.check((3.7, 3.5, 0.0), 1.0) is None     # 3.5 m of path but the dock's room
    assert trigger.check((4.45, 2.125, 0.0), 2.0) is None  # in the doorway, on the east side: 3.9 m
    event = trigger.check((5.2, 2.125, 0.0), 3.0)          # outside and 4.7 m of path away
    assert event is not None and event.t == 3.0 and event.outside_dock_room and event.rooms_away == 1
    assert event.shortest_path_m == pytest.approx(5.2 - (grid.dock.x + R), abs=0.06)
    assert trigger.check((7.0, 1.0, 0.0), 4.0) is None and trigger.event is event   # once


def test_on_a_one_room_map_distance_alone_sends_home():
    from hil_sim.standin.send_home import SendHomeConfig, SendHomeTrigger

    trigger = SendHomeTrigger(box_room(), R, SendHomeConfig(far_m=3.0))
    assert trigger.one_room
    assert trigger.check((3.0, 2.0, 0.0), 1.0) is None      # 2.5 m
    event = trigger.check((4.0, 2.0, 0.0), 2.0)
    assert event is not None and not event.outside_dock_room and event.rooms_away == 0


def test_send_home_config_names_the_field():
    from hil_sim.standin.send_home import SendHomeConfig, default_battery
    from hil_sim.world.config import ConfigError

    assert SendHomeConfig(far_m=6.0).battery == pytest.approx(0.18) == default_battery()
    for kwargs, message in (({"far_m": 0.0}, "far_m = 0.0: expected a finite number of metres > 0"),
                            ({"far_m": math.inf}, "far_m = inf"),
                            ({"far_m": 6.0, "battery": 1.0}, "battery = 1.0: expected a fraction in (0, 1)")):
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
            SendHomeConfig(**kwargs)


def test_the_homing_summary_times_the_trip_and_measures_the_path():
    from hil_sim.standin.send_home import (
        SendHomeConfig,
        SendHomeTrigger,
        homing_over,
        homing_summary,
    )

    grid = two_rooms()
    trigger = SendHomeTrigger(grid, R, SendHomeConfig(far_m=4.0))
    times = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
    xs = [2.0, 5.2, 6.2, 4.2, 1.2, 0.525]           # out east, sent home at 10 s, a detour, home
    trajectory = [(x, 2.125, 0.0) for x in xs]
    for p, t in zip(trajectory, times, strict=True):
        trigger.check(p, t)
    transitions = [{"t": 10.2, "to": "LOW_BATTERY"}, {"t": 10.4, "to": "SEEKING_DOCK"},
                   {"t": 41.0, "to": "DOCKING"}, {"t": 48.0, "to": "CHARGING", "battery": 0.15}]
    assert not homing_over(trigger.event, transitions[:3]) and homing_over(trigger.event, transitions)
    h = homing_summary(trigger, times, trajectory, transitions)
    assert h["sent_home"] and h["sent_home_at_s"] == 10.0 and h["sent_home_pose"] == [5.2, 2.125, 0.0]
    assert h["rooms_away"] == 1 and h["outside_dock_room"]
    assert h["seek_s"] == {"docking": 31.0, "charging": 38.0} and h["charging_battery"] == 0.15
    assert h["driven_m"] == pytest.approx(1.0 + 2.0 + 3.0)            # 10 s to 40 s: the last point is after 48 s
    assert h["path_ratio"] == pytest.approx(6.0 / h["shortest_path_m"], abs=1e-3)
    assert h["human_assist_at_s"] is None
    never = SendHomeTrigger(grid, R, SendHomeConfig(far_m=4.0))
    assert homing_summary(never, times, trajectory[:1] * 6, []) == {
        "far_m": 4.0, "battery_set": pytest.approx(0.18), "one_room_map": False, "sent_home": False}


def test_a_charge_cycle_runs_from_low_battery_back_to_exploring_in_time_order():
    from hil_sim.standin.send_home import charge_cycles

    def tr(t: float, a: str, b: str) -> dict:
        return {"t": t, "from": a, "to": b}

    docked_start = [tr(0.0, "EXPLORING", "CHARGING"), tr(2.2, "CHARGING", "UNDOCKING"),
                    tr(9.2, "UNDOCKING", "EXPLORING")]
    cycle = [tr(28.6, "EXPLORING", "LOW_BATTERY"), tr(28.8, "LOW_BATTERY", "SEEKING_DOCK"),
             tr(44.2, "SEEKING_DOCK", "DOCKING"), tr(55.0, "DOCKING", "CHARGING"),
             tr(62.4, "CHARGING", "UNDOCKING"), tr(69.4, "UNDOCKING", "EXPLORING")]
    assert charge_cycles(docked_start) == 0             # undocking from a docked start is no cycle
    assert charge_cycles(docked_start + cycle[:-1]) == 0  # not back to EXPLORING yet
    assert charge_cycles(docked_start + cycle) == 1
    second = [{**c, "t": c["t"] + 60.0} for c in cycle]
    assert charge_cycles(list(reversed(docked_start + cycle + second))) == 2   # ordered by time, not arrival
    # a failed docking's retry (DOCKING -> SEEKING_DOCK -> DOCKING) is still one cycle
    retry = [*cycle[:4], tr(50.0, "DOCKING", "SEEKING_DOCK"), tr(51.0, "SEEKING_DOCK", "DOCKING"), *cycle[4:]]
    assert charge_cycles(retry) == 1


def test_the_send_home_event_drops_the_world_pack_and_the_model_runs_on():
    pytest.importorskip("pybullet")
    from hil_sim.standin.send_home import SendHomeConfig, SendHomeTrigger
    from hil_sim.world.config import WorldConfig
    from hil_sim.world.physics import World

    grid = two_rooms()
    with World(WorldConfig(family="rooms", start_pose=(5.2, 2.125, 0.0)), grid) as world:
        trigger = SendHomeTrigger(grid, R, SendHomeConfig(far_m=4.0, battery=0.3))
        assert world.battery_reading().percentage == 1.0
        trigger.observe(world, world.pose(), 0.0)
        assert world.battery_reading().percentage == pytest.approx(0.3)
        world.step(0.25, 0.0)
        assert 0.299 < world.battery_reading().percentage < 0.3        # drains on from there
        trigger.observe(world, world.pose(), 0.2)                       # once only
        assert world.battery_reading().percentage < 0.3


# -- the docked start -------------------------------------------------------------------------


def test_the_docked_pose_is_docked_and_charging_and_only_the_docked_start_takes_it():
    pytest.importorskip("pybullet")
    from hil_sim.world.battery import STATUS_CHARGING
    from hil_sim.world.config import BatteryConfig, WorldConfig
    from hil_sim.world.dock_site import docked_pose, start_problem
    from hil_sim.world.physics import World

    grid = box_room()
    pose = docked_pose(grid.dock, R)
    assert pose == pytest.approx((grid.dock.x + R, grid.dock.y, math.pi))
    problem = start_problem(grid, pose, R)          # --start-pose refuses it: that is --start docked
    assert problem is not None and "clear of the dock's body" in problem and "--start docked" in problem
    cfg = WorldConfig(family="paper", start_pose=pose, battery=BatteryConfig(initial_fraction=0.5))
    with World(cfg, grid) as world:
        assert world.docked()
        first = world.battery_reading()          # before any step: a controller's first reading
        assert first.power_supply_status == STATUS_CHARGING and first.current > 0 and first.percentage == 0.5
        outcome = world.step(0.0, 0.0)
        assert outcome.docked and not outcome.in_contact and world.collisions == 0
        reading = world.battery_reading()
        assert reading.power_supply_status == STATUS_CHARGING and reading.percentage > 0.5


# -- battery budget and the far trials' figures ----------------------------------------------


def test_the_far_drain_scale_gives_the_trip_home_its_budget():
    from hil_sim.standin.far_trials import FAR_BUDGET_S, far_drain_scale
    from hil_sim.world.battery import battery_reading, battery_step, initial_battery
    from hil_sim.world.config import BatteryConfig, RobotConfig

    scale = far_drain_scale()
    assert scale == pytest.approx(2.363, abs=1e-3)
    cfg = BatteryConfig().scaled(scale, 1.0, 0.18)
    state = initial_battery(cfg)
    for _ in range(int(FAR_BUDGET_S / 0.2)):
        state = battery_step(state, cfg, 0.2, RobotConfig().linear_speed, 0.0, False)
    assert battery_reading(state, cfg).percentage == pytest.approx(0.10, abs=1e-6)


def _far_summary(sent: bool, charging: float | None = None, assist: float | None = None, battery: float = 0.15):
    transitions = [{"t": 30.2, "to": "LOW_BATTERY"}, {"t": 30.4, "to": "SEEKING_DOCK"}]
    if charging is not None:
        transitions += [{"t": 30.0 + charging - 12, "to": "DOCKING"}, {"t": 30.0 + charging, "to": "CHARGING"}]
    if assist is not None:
        transitions.append({"t": 30.0 + assist, "to": "HUMAN_ASSIST"})
    homing = {"sent_home": sent}
    if sent:
        homing.update({"sent_home_at_s": 30.0, "sent_home_pose": [7.0, 9.0, 0.5], "outside_dock_room": True,
                       "rooms_away": 2, "shortest_path_m": 6.5, "driven_m": 13.0 if charging else 30.0,
                       "path_ratio": 2.0 if charging else 4.6,
                       "seek_s": {"docking": None if charging is None else charging - 12, "charging": charging},
                       "charging_battery": None if charging is None else battery,
                       "human_assist_at_s": assist})
    return {"mode_transitions": transitions if sent else [], "homing": homing, "collisions": 2 if sent else 0,
            "collision_events": [{"t": 12.0, "x": 0, "y": 0, "mode": "EXPLORING"},
                                 {"t": 31.0, "x": 0, "y": 0, "mode": "SEEKING_DOCK"}] if sent else [],
            "docking": {"contacts": [{"t": 0.0, "lateral_m": 0.0, "heading_deg": 0.0},
                                     {"t": 30.0 + (charging or 0), "lateral_m": 0.003, "heading_deg": 2.0}]}}


def test_far_outcomes_and_their_summary():
    from hil_sim.standin.far_trials import far_outcome, summarise_far

    docked = far_outcome(_far_summary(True, charging=120.0))
    assert docked["docked"] and docked["result"] == "docked" and docked["seconds"] == 120.0
    assert docked["lateral_m"] == 0.003 and docked["docking_entries"] == 1 and docked["rooms_away"] == 2
    assert docked["collisions"] == 2 and docked["collisions_after_send_home"] == 1
    assist = far_outcome(_far_summary(True, assist=300.0))
    assert not assist["docked"] and assist["result"] == "human_assist" and assist["final_mode"] == "HUMAN_ASSIST"
    late = far_outcome(_far_summary(True, charging=310.0, battery=0.09))
    assert not late["docked"] and late["result"] == "critical"
    assert far_outcome(_far_summary(True))["result"] == "ended"
    never = far_outcome(_far_summary(False))
    assert never == {"collisions": 0, "final_mode": None, "sent_home": False, "docked": False,
                     "result": "not_sent_home"}
    attempts = [{"seed": k, **a} for k, a in enumerate((docked, assist, never, far_outcome(_far_summary(True, 80.0))))]
    s = summarise_far(attempts)
    assert (s["attempts"], s["sent_home"], s["not_sent_home"], s["docked"], s["human_assist"]) == (4, 3, 1, 2, 1)
    assert s["time_to_dock_s"] == {"median": 100.0, "max": 120.0} and s["path_ratio"]["median"] == 2.0
    assert s["failures"] == {"1": "human_assist", "2": "not_sent_home"} and s["rooms_away"]["min"] == 2
    assert (s["collisions"], s["collisions_after_send_home"]) == (6, 3)
