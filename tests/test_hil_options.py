"""Where a dock may stand and the robot start (`mmqn hil --dock-pose`, `--start-pose`, the
demo's start-room dock), the docking trials' figures, and the HIL commands' argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest


def test_dock_alignment_and_trial_outcome():
    from hil_sim.standin.dock_trials import outcome, summarise
    from hil_sim.world.dock_site import dock_alignment
    from hil_sim.world.grid import DockSite

    dock = DockSite(1.0, 2.0, math.pi / 2)                  # facing +y: docked, the robot faces -y
    lateral, heading = dock_alignment((0.99, 2.2, -math.pi / 2 + math.radians(3)), dock)
    assert lateral == pytest.approx(0.01) and heading == pytest.approx(3.0)
    summary = {"mode_transitions": [{"t": 1.0, "to": "LOW_BATTERY"}, {"t": 1.2, "to": "SEEKING_DOCK"},
                                    {"t": 2.0, "to": "DOCKING"}, {"t": 15.5, "to": "CHARGING"}],
               "docking": {"contacts": [{"t": 15.3, "lateral_m": -0.002, "heading_deg": 1.1}]}, "collisions": 0}
    done = outcome(summary)
    assert done == {"docked": True, "seconds": 13.5, "lateral_m": -0.002, "heading_deg": 1.1, "docking_entries": 1,
                    "collisions": 0, "final_mode": "CHARGING"}
    failed = outcome({"mode_transitions": [{"t": 2.0, "to": "DOCKING"}, {"t": 90.0, "to": "HUMAN_ASSIST"}]})
    assert not failed["docked"] and failed["seconds"] is None and failed["final_mode"] == "HUMAN_ASSIST"
    s = summarise([{"seed": 0, **done}, {"seed": 1, **failed}])
    assert s["success_rate"] == 0.5 and s["time_to_dock_s"] == {"median": 13.5, "max": 13.5}
    assert s["lateral_error_m"]["max"] == 0.002 and s["failures"] == {"1": "HUMAN_ASSIST"}


# -- dock placement (--dock-pose, the demo's start-room dock) -------------------------------------


def test_dock_site_checks_say_what_is_wrong():
    from hil_sim.world.dock_site import dock_site_problem
    from hil_sim.world.grid import DockSite
    from tests.worlds import box_room

    grid = box_room()          # 6 x 4 m, one-cell walls, start (3, 2)
    assert dock_site_problem(grid, grid.dock, 0.175, grid.start) is None
    cases = {
        DockSite(6.5, 2.0, math.pi): "inside the 6 x 4 m map",
        DockSite(0.2, 2.0, 0.0): "on free space, found it inside a wall",
        DockSite(0.35, 2.0, math.pi): "to face free space",
        DockSite(3.2, 2.0, 0.0): "clear of the robot's start",
        DockSite(3.0, 1.0, math.nan): "finite numbers",
    }
    for dock, message in cases.items():
        problem = dock_site_problem(grid, dock, 0.175, grid.start)
        assert problem is not None and message in problem and problem.startswith("expected"), (dock, problem)


def test_the_start_room_dock_is_valid_seen_from_the_start_and_faces_it():
    from controller.geometry import wrap_angle
    from hil_sim.world.dock_site import (
        dock_site_problem,
        in_line_of_sight,
        place_dock,
        start_room_dock,
    )
    from hil_sim.world.maps import generate_map
    from tests.worlds import box_room

    grid = generate_map("rooms", 10_000)
    dock = start_room_dock(grid, 0.175)
    assert dock is not None and dock_site_problem(grid, dock, 0.175, grid.start) is None
    docked = (dock.x + 0.175 * math.cos(dock.yaw), dock.y + 0.175 * math.sin(dock.yaw))
    assert in_line_of_sight(grid, grid.start[:2], docked)
    assert 2.0 <= math.dist(grid.start[:2], docked) <= 6.0
    to_start = math.atan2(grid.start[1] - docked[1], grid.start[0] - docked[0])
    assert abs(wrap_angle(to_start - dock.yaw)) < math.radians(5)      # met head-on from the start
    moved = place_dock(grid, (dock.x, dock.y, dock.yaw), 0.175)
    assert moved.dock == dock and moved.start == grid.start and np.array_equal(moved.occupancy, grid.occupancy)
    # the box room: start (3, 2) in a 6 x 4 m room; the west and east walls face it squarely, 2.5 m off
    room = box_room()
    square = start_room_dock(room, 0.175)
    assert square is not None and abs(square.y - 2.0) < 0.2 and min(square.x, room.width_m - square.x) < 0.5
    assert start_room_dock(room, 0.175, near=(5.0, 6.0)) is None        # nothing that far in a 6 x 4 m room


def test_the_start_room_dock_is_not_seen_through_aligned_doorways():
    """rooms 10001: a clear line from the start runs through two doorways to the south wall,
    6 m off; the start's room ends at its doors (start_room), so the dock stands in it."""
    from hil_sim.world.dock_site import in_line_of_sight, start_room, start_room_dock
    from hil_sim.world.maps import generate_map

    grid = generate_map("rooms", 10_001)
    far = (4.875, 0.525)                                               # the docked pose the clear line allowed
    assert in_line_of_sight(grid, grid.start[:2], far)
    in_room = start_room(grid)
    assert in_room(*grid.start[:2]) and not in_room(*far)
    dock = start_room_dock(grid, 0.175)
    assert dock is not None and in_room(dock.x + 0.675 * math.cos(dock.yaw), dock.y + 0.675 * math.sin(dock.yaw))
    assert math.dist(grid.start[:2], (dock.x, dock.y)) < 3.0


# -- CLI argument checks ------------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--family", "castle"], "--family 'castle': expected one of rooms"),
    (["--duration", "-5"], "--duration -5: expected a number of seconds > 0"),
    (["--fault", "depth:dropout"], "--fault 'depth:dropout'"),
    (["--depth-size", "640by480"], "--depth-size '640by480': expected WIDTHxHEIGHT"),
    (["--depth-size", "40x30"], "found 40 x 30"),
    (["--clock", "fast"], "--clock 'fast': expected one of lockstep, realtime"),
    (["--summary", "/nonexistent/dir/s.json"], "--summary /nonexistent/dir/s.json: directory"),
    (["--dock-pose", "4.6,8.75"], "--dock-pose '4.6,8.75': expected X,Y,YAW (three numbers"),
    (["--dock-pose", "4.6,north,0"], "found 3 field(s) not all numbers"),
    (["--dock-pose", "4.6,8.75,inf"], "--dock-pose '4.6,8.75,inf': expected finite numbers, found NaN or Inf"),
    (["--dock-pose", "12,3,0"], "--dock-pose 12,3,0 on rooms 10000: expected the dock's 0.3 x 0.1 m body inside"),
    (["--dock-pose", "4.4,4,0"], "expected the dock's body on free space, found it inside a wall or obstacle"),
    (["--dock-pose", "9.7,4,0"], "expected the dock to face free space"),
    (["--dock-pose", "7.125,9.65,-1.5708", "--no-dock"], "found --no-dock too"),
    (["--start-pose", "0.1,0.1,0"], "--start-pose 0.1,0.1,0 on rooms 10000: expected the 0.175 m footprint inside"),
    (["--start-pose", "4.7,4.125,0"], "expected the robot clear of the dock's body, found it 0.10 m from it"),
    (["--start-pose", "5,5"], "--start-pose '5,5': expected X,Y,YAW"),
    (["--odom-drift", "-1"], "--odom-drift -1: expected a factor in [0, 100] (1 = the Kobuki-class drift, 0 = exact"),
    (["--odom-drift", "nan"], "--odom-drift nan: expected a factor in [0, 100]"),
    (["--odom-drift", "inf"], "--odom-drift inf: expected a factor"),
    (["--fault", "odom:jump=0:5"], "--fault 'odom:jump=0:5': jump '0' m"),
    (["--fault", "depth:reset:5"], "kind 'reset' is odometry's: it applies to odom only"),
    (["--start-pose", "4.775,4.125,3.1416"], "found it 0.18 m from it (its centre; more than 0.195 m is clear, "
                                             "and `--start docked` starts on the dock)"),
    (["--start", "dock"], "--start 'dock': expected one of map, docked"),
    (["--start", "docked", "--start-pose", "5,5,0"], "--start docked: expected the docked start or --start-pose"),
    (["--start", "docked", "--no-dock"], "--start docked: expected a dock to start on, found --no-dock"),
    (["--send-home-far", "nan"], "--send-home-far nan: expected a finite number of metres > 0"),
    (["--send-home-far", "0"], "--send-home-far 0: expected a finite number of metres > 0"),
    (["--send-home-far", "6", "--no-dock"], "--send-home-far 6: expected a dock to send the robot home to"),
    (["--send-home-far", "6", "--send-home-battery", "1"], "--send-home-battery 1: expected a fraction in (0, 1)"),
    (["--send-home-battery", "0.5"], "--send-home-battery: expected --send-home-far METRES with it"),
    (["--stop-after-homing"], "--stop-after-homing: expected --send-home-far METRES with it"),
    (["--stop-after-cycles", "0"], "--stop-after-cycles 0: expected a number of charge cycles >= 1"),
    (["--stop-after-cycles", "2", "--no-dock"], "--stop-after-cycles 2: expected a dock to charge at, found --no-dock"),
    (["--fault", "odom:freeze:home+5-60"], "--fault 'odom:freeze:home+5-60': a home+ time counts from "
                                           "--send-home-far's event; expected --send-home-far METRES with it"),
])
def test_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    _one_line_error(["hil", *argv], message, capsys)


@pytest.mark.parametrize("argv, message", [
    (["--family", "castle"], "--family 'castle': expected one of rooms"),
    (["--attempts", "0"], "--attempts 0: expected an integer in [1, 1000]"),
    (["--duration", "1"], "--duration 1: expected simulated seconds in [5, 3600]"),
    (["--start", "near"], "--start 'near': expected one of view, far"),
    (["--keep-failed", "/dev/null/kept"], "--keep-failed /dev/null/kept: cannot create the directory"),
    (["--map-seed", "-1"], "--map-seed -1: expected an integer in [0,"),
    (["--first-seed", "-2"], "--first-seed -2: expected an integer >= 0"),
    (["--model", "/nonexistent/m.onnx"], "--model /nonexistent/m.onnx: model file: expected an existing file"),
    (["--out", "/nonexistent/dir/t.json"], "--out /nonexistent/dir/t.json: directory"),
])
def test_dock_trials_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    _one_line_error(["dock-trials", *argv], message, capsys)


def _one_line_error(argv: list[str], message: str, capsys) -> None:
    from mmqn_cli.main import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1
