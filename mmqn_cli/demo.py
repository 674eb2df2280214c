"""`mmqn demo`: the controller node and the pybullet HIL stand-in, two processes over DDS.

The shipped model explores a held-out map for four simulated minutes in lockstep, with one
docking cycle (docs/docking.md): the battery starts just above `battery_low` and drains fast, so the
robot seeks the dock, docks, charges to `battery_resume`, undocks and explores on. Then the
summary is printed beside the reactive baseline on the same map and steps, and the
trajectory PNG, the summary JSON and an MCAP recording land in demo_output/. Nothing to
configure; both processes end on any error or Ctrl-C.

The dock is put in the start room (`mmqn hil --dock-pose`): on rooms 10000 the map's own
dock is two rooms from the start, and the learned policy, seeking, circles the start room and
leaves it only late: measured with the map's dock, 115 s of seeking without seeing it, then
the critical battery and HUMAN_ASSIST (docs/docking.md: finding the dock is the weak point).
The demo shows the docking cycle, not a search it cannot win.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import time
from pathlib import Path
from typing import Any

from controller.errors import UserInputError
from controller.validation import check_output_dir

DEFAULT_OUT = Path("demo_output")
CONTROLLER_START_S = 60.0     # model load and discovery, on a loaded 2-core machine
# One docking cycle in the demo's time (docs/hil.md): the Kobuki pack (32 Wh, ~13 W exploring)
# drained 8x loses the 0.02 margin in ~23 s of exploring and would reach battery_critical
# (0.1) after ~2 min of seeking; charged 80x (net ~2.3 kW on the dock) it goes from
# battery_low to battery_resume in ~37 s.
BATTERY_MARGIN = 0.02
DRAIN_SCALE = 8.0
CHARGE_SCALE = 80.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", default="rooms", help="map family (rooms, corridors, dead_ends, cluttered, paper)")
    parser.add_argument("--map-seed", type=int, default=10_000, help="map seed; 10000-10099 are held out from training")
    parser.add_argument("--duration", type=float, default=240.0,
                        help="simulated seconds (default 240: one docking cycle and exploring after it)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory (default demo_output/)")


def _interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.1f} ms"


def report(s: dict[str, Any], baseline: Any, domain: int, out: dict[str, Path]) -> str:
    period, wall_period, lat = s["control_period_sim_s"], s["control_period_wall_s"], s["sensor_to_cmd_vel_s"]
    speed = s["sim_seconds"] / s["wall_seconds"] if s["wall_seconds"] else float("nan")
    lines = [
        f"map             {s['map']['family']} seed {s['map']['seed']} ({s['map']['split']})",
        (f"controller      mmqn run, model {s['model_id']}, lockstep over DDS "
         f"(ROS_DOMAIN_ID {domain}, localhost only)"),
        f"simulated       {s['sim_seconds']:.0f} s in {s['wall_seconds']:.1f} s wall ({speed:.1f}x real time)",
        f"coverage        {s['coverage']:.1%} of reachable cells visited, {s['seen']:.1%} seen by the camera",
        (f"                reactive baseline, same map, start and steps: {baseline.coverage:.1%} visited, "
         f"{baseline.collisions} collisions"),
        f"collisions      {s['collisions']} distinct contacts",
        f"shield vetoes   {s['shield_vetoes']}",
        f"mode changes    {s['mode_changes']} (modes seen: {', '.join(s['modes']) or 'none'})",
        *docking_lines(s),
        (f"control loop    period p50 {_ms(period['p50'])}, p99 {_ms(period['p99'])} of sim time; "
         f"wall p50 {_ms(wall_period['p50'])}, p99 {_ms(wall_period['p99'])}"),
        f"sensor->cmd_vel p50 {_ms(lat['p50'])}, p99 {_ms(lat['p99'])} (wall, depth publish to the next cmd_vel)",
        (f"lockstep        {s['lockstep_timeouts']} timeouts, {s['cmd_vel']['count']} cmd_vel, "
         f"{s['cmd_vel']['non_finite']} non-finite"),
    ]
    lines += [f"{name:<16}{path}" for name, path in out.items()]
    return "\n".join(lines)


def _battery(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def docking_lines(s: dict[str, Any]) -> list[str]:
    """The docking cycle: every mode change with its sim time, reason and battery; dockings,
    time docked, the battery's range; the path driven in each mode."""
    d = s.get("docking", {})
    lines = [f"{'':16}{tr['t']:6.1f} s  {tr['from']} -> {tr['to']}: {tr['reason']} (battery {_battery(tr['battery'])})"
             for tr in s.get("mode_transitions", [])]
    pose = d.get("dock_pose")
    where = (f" at ({pose[0]:.2f}, {pose[1]:.2f}) m facing {math.degrees(pose[2]):.0f} deg, "
             f"{'placed with --dock-pose' if d.get('dock_placed') == '--dock-pose' else 'the map site'}"
             if pose else "")
    lines.append(f"docking         dockings {d.get('dockings', 0)}, {d.get('docked_s', 0.0):.1f} s docked{where}")
    lines.append(f"battery         min {_battery(d.get('battery_min'))}, max {_battery(d.get('battery_max'))}")
    driven: dict[str, float] = {}
    for seg in s.get("path_segments", []):
        driven[seg["mode"]] = driven.get(seg["mode"], 0.0) + seg["distance_m"]
    lines.append("path per mode   " + (", ".join(f"{m} {v:.1f} m" for m, v in driven.items() if m != "none")
                                      or "none"))
    return lines


def demo_dock(family: str, seed: int) -> tuple[tuple[float, float, float] | None, str]:
    """(the --dock-pose to use, the line that says where the dock is and why)."""
    from hil_sim.world.config import WorldConfig
    from hil_sim.world.dock_site import start_room_dock
    from hil_sim.world.maps import generate_map

    wc = WorldConfig(family=family)
    grid = generate_map(family, seed, wc.map)
    dock = start_room_dock(grid, wc.robot.radius)
    if dock is None:
        return None, f"dock: the map's own site (no wall in the start room takes a dock on {family} {seed})"
    return (dock.x, dock.y, dock.yaw), (
        f"dock: placed in the start room at ({dock.x:.2f}, {dock.y:.2f}) m facing {math.degrees(dock.yaw):.0f} deg "
        "(mmqn hil --dock-pose) instead of the map's site: seeking, the learned policy circles its start room; "
        "on rooms 10000 it did not find the map's dock, two rooms away, before the battery was critical "
        "(docs/hil.md)")


def main(args: argparse.Namespace) -> int:
    from hil_sim.standin.launch import (
        Process,
        controller_command,
        mmqn_command,
        private_domain,
        ros_environment,
    )
    from mmqn_cli.hil import check_map_options

    check_map_options(args.family, args.map_seed)
    if not args.duration > 0 or args.duration > 3600:
        raise UserInputError(f"--duration {args.duration:g}: expected simulated seconds in (0, 3600]")
    out = check_output_dir(args.out, "--out")   # results of the last demo: replaced each time
    paths = {"trajectory PNG": out / "trajectory.png", "summary JSON": out / "summary.json",
             "MCAP recording": out / "run.mcap"}
    from controller.core.config import ControllerConfig
    from hil_sim.world.dock_site import format_pose

    battery_start = ControllerConfig().battery_low + BATTERY_MARGIN   # the controller runs its defaults
    dock_pose, dock_line = demo_dock(args.family, args.map_seed)
    domain = private_domain()
    env = ros_environment(domain)
    hil_argv = mmqn_command("hil", "--family", args.family, "--map-seed", str(args.map_seed),
                            "--duration", f"{args.duration:g}", "--wait", f"{CONTROLLER_START_S:g}",
                            "--battery-start", f"{battery_start:g}", "--battery-drain-scale", f"{DRAIN_SCALE:g}",
                            "--battery-charge-scale", f"{CHARGE_SCALE:g}",
                            *(("--dock-pose", format_pose(dock_pose)) if dock_pose is not None else ()),
                            "--png", str(paths["trajectory PNG"]), "--summary", str(paths["summary JSON"]),
                            "--record", str(paths["MCAP recording"]))
    print(f"starting the controller node and the HIL stand-in (ROS_DOMAIN_ID {domain}); logs in {out}/")
    print(f"battery: starts at {battery_start:g} (battery_low {ControllerConfig().battery_low:g} + "
          f"{BATTERY_MARGIN:g}), drained {DRAIN_SCALE:g}x, charged {CHARGE_SCALE:g}x: one docking cycle")
    print(dock_line)
    # Ctrl-C and SIGTERM alike end both children (they run in their own sessions, so nothing
    # else would): SIGINT may arrive ignored (a background job), so both are set explicitly.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    processes: list[Process] = []
    try:
        controller = Process("controller", controller_command(seed=0), env, out / "controller.log")
        processes.append(controller)
        hil = Process("hil", hil_argv, env, out / "hil.log")
        processes.append(hil)
        while hil.alive():
            if not controller.alive():
                raise UserInputError(f"the controller node exited early (status {controller.popen.returncode}); "
                                     f"its log ({controller.log}) ends:\n{controller.tail()}")
            hil.wait(0.5)
        if hil.popen.returncode != 0:
            raise UserInputError(f"the HIL stand-in failed (status {hil.popen.returncode}); "
                                 f"its log ({hil.log}) ends:\n{hil.tail()}")
    finally:
        for p in reversed(processes):    # the controller last: its final zero twist goes nowhere
            p.stop()
    started = time.perf_counter()
    from hil_sim.standin.baseline import reactive_baseline

    summary = json.loads(paths["summary JSON"].read_text())
    from hil_sim.world.config import WorldConfig

    steps = round(summary["sim_seconds"] / WorldConfig().control_period_s)
    baseline = reactive_baseline(args.family, args.map_seed, steps)
    print(report(summary, baseline, domain, paths))
    print(f"(reactive baseline computed in-process in {time.perf_counter() - started:.1f} s)")
    return 0
