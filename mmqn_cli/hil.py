"""`mmqn hil`: the pybullet HIL stand-in node (the robot's driver topics over ROS 2).

Every argument is checked before the world or ROS starts, so a bad one fails in one line
naming it (exit 2) with nothing written.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from controller.errors import UserInputError

SIZE = re.compile(r"^(\d+)x(\d+)$")
MIN_SIZE, MAX_SIZE = (80, 60), (1280, 960)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", default="rooms", help="map family: rooms, corridors, dead_ends, cluttered, paper")
    parser.add_argument("--map-seed", type=int, default=10_000, help="map seed; 10000-10099 are held out from training")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    parser.add_argument("--clock", default="lockstep", help="lockstep (default: sim time waits for the controller) "
                        "or realtime (sensors at their real rates)")
    parser.add_argument("--duration", type=float, default=180.0, help="sim seconds to run (default 180)")
    parser.add_argument("--depth-encoding", default="16UC1", help="16UC1 millimetres (OpenNI, default) or 32FC1 metres")
    parser.add_argument("--depth-size", default="640x480", help="published depth image WIDTHxHEIGHT (default 640x480)")
    parser.add_argument("--render-size", default=None,
                        help="rendered WIDTHxHEIGHT, upsampled (nearest) to --depth-size; default 160x120 "
                             "(640x480 renders at ~60 ms a frame: too slow for 30 Hz)")
    parser.add_argument("--rate-scale", type=float, default=1.0,
                        help="realtime: sensors at this multiple of their rates (2 = twice)")
    parser.add_argument("--fault", action="append", default=[], metavar="SENSOR:KIND:START-END",
                        help="a scheduled fault, repeatable: depth:dropout:30-40, ir:nan:5-9, depth:latency=0.3:10-20, "
                             "battery:dead:60 (sensors depth, ir, battery, dock, bumper, odom; kinds dropout, frozen, "
                             "nan, inf, latency=S, dead; odom also freeze:START-END, reset:T, jump[=METRES]:T)")
    parser.add_argument("--odom-drift", type=float, default=1.0, metavar="SCALE",
                        help="the odometry's drift, a multiple of the Kobuki-class model (docs/hil.md; default 1, "
                             "0 = exact odometry relative to the start pose)")
    parser.add_argument("--record", type=Path, default=None,
                        help="record the run to this MCAP file (Foxglove opens it)")
    parser.add_argument("--summary", type=Path, default=None, help="write the run summary JSON here")
    parser.add_argument("--png", type=Path, default=None, help="write the trajectory PNG here")
    parser.add_argument("--trace", type=Path, default=None,
                        help="write every cmd_vel (sim time, linear, angular, pose) to this CSV")
    parser.add_argument("--lockstep-timeout", type=float, default=2.0,
                        help="wall seconds to wait for a cmd_vel per lockstep tick before stepping anyway")
    parser.add_argument("--wait", type=float, default=60.0, help="lockstep: wall seconds to wait for a controller")
    parser.add_argument("--controller-node", default="mmqn_controller",
                        help="the controller's node name (its ~/mode topic is counted in the summary)")
    parser.add_argument("--battery-start", type=float, default=None,
                        help="battery fraction at the start (0-1; default full)")
    parser.add_argument("--battery-drain-scale", type=float, default=1.0,
                        help="drain this many times faster than the Kobuki pack (short docking runs: 100)")
    parser.add_argument("--battery-charge-scale", type=float, default=1.0,
                        help="charge this many times faster on the dock")
    parser.add_argument("--dock-noise", type=float, default=0.01,
                        help="detected_dock_pose noise, m on x and y and rad on yaw (default 0.01)")
    parser.add_argument("--no-dock", action="store_true",
                        help="leave the map's dock site empty: never seen, never charges (HUMAN_ASSIST tests)")
    parser.add_argument("--dock-pose", default=None, metavar="X,Y,YAW",
                        help="put the dock here instead of the map's site: its front face's centre (x, y, map "
                             "metres, origin at the map's lower-left corner) and its outward normal (yaw, rad). "
                             "Checked: inside the map, on free space, facing 0.5 m of free, reachable space, "
                             "clear of the start (the demo uses it to put the dock in the start room)")
    parser.add_argument("--start-pose", default=None, metavar="X,Y,YAW",
                        help="start the robot here (map metres, radians) instead of the map's start; free, "
                             "reachable and clear of the dock (`mmqn dock-trials` uses it)")
    parser.add_argument("--start", default="map", metavar="{map,docked}",
                        help="map: the map's start (default); docked: on the dock (the map's or --dock-pose's), "
                             "in the docked pose, charging from the first tick")
    parser.add_argument("--send-home-far", type=float, default=None, metavar="METRES",
                        help="the first time the robot is outside the dock's room and METRES of free path from "
                             "the docked pose, set the pack to --send-home-battery (a load spike); the summary "
                             "reports the trip home under `homing`")
    parser.add_argument("--send-home-battery", type=float, default=None, metavar="F",
                        help="the fraction the pack drops to (default the controller's battery_low - 0.02)")
    parser.add_argument("--stop-after-homing", action="store_true",
                        help="end the run once the robot, sent home, reaches CHARGING or HUMAN_ASSIST (a trip "
                             "home that began is followed past --duration, 900 s at most)")
    parser.add_argument("--stop-after-cycles", type=int, default=None, metavar="N",
                        help="end the run once the controller has made N charge cycles (LOW_BATTERY, "
                             "through a charge, back to EXPLORING from UNDOCKING), or at --duration if sooner")
    parser.add_argument("--print-summary", action="store_true", help="print the summary JSON when done")


def parse_size(option: str, text: str) -> tuple[int, int]:
    m = SIZE.match(text.strip())
    if m is None:
        raise UserInputError(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, as 640x480")
    w, h = int(m.group(1)), int(m.group(2))
    if not (MIN_SIZE[0] <= w <= MAX_SIZE[0] and MIN_SIZE[1] <= h <= MAX_SIZE[1]):
        raise UserInputError(f"{option} {text}: expected {MIN_SIZE[0]}-{MAX_SIZE[0]} x {MIN_SIZE[1]}-{MAX_SIZE[1]} "
                             f"pixels (the controller needs at least 80 x 60), found {w} x {h}")
    return w, h


def _positive(option: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise UserInputError(f"{option} {value:g}: expected a number of seconds > 0")
    return value


def check_map_options(family: str, map_seed: int) -> None:
    """--family and --map-seed, as every command that runs a map takes them."""
    from hil_sim.world.grid import MapFamily
    from hil_sim.world.maps import SEED_MAX

    families = [f.value for f in MapFamily]
    if family not in families:
        raise UserInputError(f"--family {family!r}: expected one of {', '.join(families)}")
    if not 0 <= map_seed <= SEED_MAX:
        raise UserInputError(f"--map-seed {map_seed}: expected an integer in [0, {SEED_MAX}]")


def build_config(args: argparse.Namespace):
    """The HilConfig for these arguments, or a UserInputError naming the bad one."""
    from hil_sim.standin.clock import ClockMode
    from hil_sim.standin.config import HilConfig
    from hil_sim.standin.fault_schedule import parse_faults
    from hil_sim.standin.record import check_writable
    from hil_sim.standin.sensors import DepthFormat

    check_map_options(args.family, args.map_seed)
    if args.seed < 0:
        raise UserInputError(f"--seed {args.seed}: expected an integer >= 0")
    clocks = [c.value for c in ClockMode]
    if args.clock not in clocks:
        raise UserInputError(f"--clock {args.clock!r}: expected one of {', '.join(clocks)}")
    _positive("--duration", args.duration)
    _positive("--lockstep-timeout", args.lockstep_timeout)
    _positive("--wait", args.wait)
    if not (math.isfinite(args.rate_scale) and 0.1 <= args.rate_scale <= 10):
        raise UserInputError(f"--rate-scale {args.rate_scale:g}: expected a factor in [0.1, 10]")
    encodings = ("16UC1", "32FC1")
    if args.depth_encoding not in encodings:
        raise UserInputError(f"--depth-encoding {args.depth_encoding!r}: expected one of {', '.join(encodings)}")
    width, height = parse_size("--depth-size", args.depth_size)
    if args.render_size is None:
        rw, rh = min(width, 160), min(height, 120)
    else:
        rw, rh = parse_size("--render-size", args.render_size)
    if rw > width or rh > height:
        raise UserInputError(f"--render-size {rw}x{rh}: expected at most --depth-size {width}x{height}")
    if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", args.controller_node):
        raise UserInputError(f"--controller-node {args.controller_node!r}: expected a ROS node name")
    faults = parse_faults(args.fault)
    odom_drift = _odom_drift(args.odom_drift)
    battery, dock = _battery_and_dock(args)
    dock_pose, start_pose = _poses(args)
    send_home = _send_home(args)
    cycles = args.stop_after_cycles
    if cycles is not None and cycles < 1:
        raise UserInputError(f"--stop-after-cycles {cycles}: expected a number of charge cycles >= 1")
    if cycles is not None and args.no_dock:
        raise UserInputError(f"--stop-after-cycles {cycles}: expected a dock to charge at, found --no-dock")
    relative = [spec for spec, f in zip(args.fault, faults, strict=True) if f.after_send_home]
    if relative and send_home is None:
        raise UserInputError(f"--fault {relative[0]!r}: a home+ time counts from --send-home-far's event; "
                             "expected --send-home-far METRES with it, found none")
    outputs = {}
    for option, path in (("--record", args.record), ("--summary", args.summary), ("--png", args.png),
                         ("--trace", args.trace)):
        outputs[option] = None if path is None else check_writable(path, option)
    return HilConfig(
        family=args.family, map_seed=args.map_seed, seed=args.seed, clock=ClockMode(args.clock),
        duration_s=args.duration, depth=DepthFormat(width, height, args.depth_encoding, rw, rh),
        rate_scale=args.rate_scale, faults=faults, fault_specs=tuple(args.fault), record=outputs["--record"],
        summary=outputs["--summary"], png=outputs["--png"], trace=outputs["--trace"],
        lockstep_timeout_s=args.lockstep_timeout,
        wait_s=args.wait, controller_node=args.controller_node, battery=battery, dock=dock, dock_pose=dock_pose,
        start_pose=start_pose, odom_drift=odom_drift, start_docked=args.start == "docked", send_home=send_home,
        stop_after_cycles=cycles,
    )


def _odom_drift(scale: float):
    from hil_sim.world.odometry import MAX_DRIFT_SCALE, OdomDriftConfig

    if not (math.isfinite(scale) and 0.0 <= scale <= MAX_DRIFT_SCALE):
        raise UserInputError(f"--odom-drift {scale:g}: expected a factor in [0, {MAX_DRIFT_SCALE:g}] "
                             "(1 = the Kobuki-class drift, 0 = exact odometry)")
    return OdomDriftConfig(scale=scale)


def parse_pose(option: str, text: str) -> tuple[float, float, float]:
    """'X,Y,YAW' as three finite floats, or UserInputError naming the option, the form and the text."""
    parts = [v.strip() for v in text.split(",")]
    try:
        pose = tuple(float(v) for v in parts)
    except ValueError:
        pose = None
    if pose is None or len(pose) != 3:
        raise UserInputError(f"{option} {text!r}: expected X,Y,YAW (three numbers, map metres and radians, "
                             f"as 4.6,8.75,0), found {len(parts)} field(s)"
                             + ("" if pose is not None else " not all numbers"))
    if not all(math.isfinite(v) for v in pose):
        raise UserInputError(f"{option} {text!r}: expected finite numbers, found NaN or Inf")
    return pose


Pose = tuple[float, float, float]


def _poses(args: argparse.Namespace) -> tuple[Pose | None, Pose | None]:
    """--dock-pose and --start-pose, checked against the map (generated once, only when one
    is given: a few ms, no world, no ROS); the start also against the placed dock."""
    if args.dock_pose is not None and args.no_dock:
        raise UserInputError(f"--dock-pose {args.dock_pose}: expected a dock to place, found --no-dock too "
                             "(give one or the other)")
    starts = ("map", "docked")
    if args.start not in starts:
        raise UserInputError(f"--start {args.start!r}: expected one of {', '.join(starts)}")
    if args.start == "docked" and args.start_pose is not None:
        raise UserInputError(f"--start docked: expected the docked start or --start-pose {args.start_pose}, "
                             "found both (give one or the other)")
    if args.start == "docked" and args.no_dock:
        raise UserInputError("--start docked: expected a dock to start on, found --no-dock")
    if args.dock_pose is None and args.start_pose is None and args.start == "map":
        return None, None
    from hil_sim.world.config import WorldConfig
    from hil_sim.world.dock_site import docked_pose, place_dock, start_problem
    from hil_sim.world.maps import generate_map

    wc = WorldConfig(family=args.family)
    grid = generate_map(args.family, args.map_seed, wc.map)
    dock_pose = start_pose = None
    if args.dock_pose is not None:
        dock_pose = parse_pose("--dock-pose", args.dock_pose)
        grid = place_dock(grid, dock_pose, wc.robot.radius)
    if args.start_pose is not None:
        start_pose = parse_pose("--start-pose", args.start_pose)
        problem = start_problem(grid, start_pose, wc.robot.radius)
        if problem is not None:
            raise UserInputError(f"--start-pose {args.start_pose} on {args.family} {args.map_seed}: {problem}")
    if args.start == "docked":   # valid by the dock's own check: its docked pose is free and reachable
        start_pose = docked_pose(grid.dock, wc.robot.radius)
    return dock_pose, start_pose


def _send_home(args: argparse.Namespace):
    """--send-home-far, --send-home-battery and --stop-after-homing as a SendHomeConfig, or None."""
    from hil_sim.standin.send_home import SendHomeConfig, default_battery

    far, battery = args.send_home_far, args.send_home_battery
    if far is None:
        for option, given in (("--send-home-battery", battery is not None),
                              ("--stop-after-homing", args.stop_after_homing)):
            if given:
                raise UserInputError(f"{option}: expected --send-home-far METRES with it, found none")
        return None
    if not (math.isfinite(far) and far > 0):
        raise UserInputError(f"--send-home-far {far:g}: expected a finite number of metres > 0")
    if args.no_dock:
        raise UserInputError(f"--send-home-far {far:g}: expected a dock to send the robot home to, found --no-dock")
    battery = default_battery() if battery is None else battery
    if not (math.isfinite(battery) and 0.0 < battery < 1.0):
        raise UserInputError(f"--send-home-battery {battery:g}: expected a fraction in (0, 1)")
    return SendHomeConfig(far_m=far, battery=battery, stop_after=args.stop_after_homing)


def _battery_and_dock(args: argparse.Namespace):
    from hil_sim.world.config import BatteryConfig, DockConfig

    for option, value in (("--battery-drain-scale", args.battery_drain_scale),
                          ("--battery-charge-scale", args.battery_charge_scale)):
        if not (math.isfinite(value) and 0 < value <= 10_000):
            raise UserInputError(f"{option} {value:g}: expected a factor in (0, 10000]")
    start = args.battery_start
    if start is not None and not (math.isfinite(start) and 0.0 <= start <= 1.0):
        raise UserInputError(f"--battery-start {start:g}: expected a fraction in [0, 1]")
    if not (math.isfinite(args.dock_noise) and 0.0 <= args.dock_noise <= 0.5):
        raise UserInputError(f"--dock-noise {args.dock_noise:g}: expected metres (and radians) in [0, 0.5]")
    battery = BatteryConfig().scaled(args.battery_drain_scale, args.battery_charge_scale, start)
    return battery, DockConfig(detect_noise_sigma=args.dock_noise, present=not args.no_dock)


def main(args: argparse.Namespace) -> int:
    config = build_config(args)
    from controller.ros.dds_profile import apply_profile

    # Before rclpy is imported (hil_sim.standin.node): Fast DDS reads it when rclpy makes the participant.
    print(f"[mmqn hil] {apply_profile()}", file=sys.stderr, flush=True)
    from hil_sim.standin.node import run

    summary = run(config)
    if args.print_summary:
        print(json.dumps(summary, indent=2))
    return 0
