"""HIL docking: `mmqn run` (learning, checkpoints) against `mmqn hil` with a fast battery, two
processes over DDS in a domain of their own, lockstep, every process ended by the test.

The battery runs 20x faster than the Kobuki pack and charges 60x faster, so a full cycle
(explore, low, seek, dock, charge, undock) takes a few sim minutes: about 25 s of wall time
in lockstep here. Thresholds are raised (low 0.7, resume 0.9) so the seek has 0.6 of the pack
before the critical 0.1 calls a human: the learned policy is a slow dock seeker.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("pybullet")

from std_msgs.msg import String

from hil_sim.standin.launch import REPO_MODEL, Process, mmqn_command, ros_environment
from hil_sim.standin.summary import read_trace
from hil_sim.world.config import WorldConfig
from hil_sim.world.dock_site import format_pose, start_room_dock
from hil_sim.world.grid import DockSite
from hil_sim.world.maps import generate_map
from tests.ros_helpers import ros_side, unique_domain_id

pytestmark = [pytest.mark.hil, pytest.mark.timeout(240)]

TRANSITION = re.compile(r"mode (\w+) -> (\w+): (.*) \(battery ([0-9.]+|unknown)\)")
FAST_BATTERY = ("--battery-drain-scale", "20", "--battery-charge-scale", "60")


@dataclass
class Run:
    summary: dict
    transitions: list[tuple[str, str, str, str]]
    checkpoints: list[dict]          # meta.json of each checkpoint seen, in order
    log: str
    tmp: Path


def _checkpoint_meta(directory: Path) -> tuple[str, dict] | None:
    try:
        name = (directory / "latest").read_text().strip()
        return name, json.loads((directory / name / "meta.json").read_text())
    except (OSError, ValueError):
        return None   # mid-write or not yet there: the next poll sees it


@contextmanager
def docking_run(tmp: Path, family: str, map_seed: int, duration: float, hil_args: tuple[str, ...] = (),
                params: tuple[str, ...] = ()) -> Iterator[tuple[int, Process, Process]]:
    domain = unique_domain_id()
    env = ros_environment(domain)
    controller = Process("controller", mmqn_command(
        "run", "--model", str(REPO_MODEL), "--seed", "0", "--ros-args", "-p", "use_sim_time:=true",
        "-p", "learning:=true", "-p", f"checkpoint_dir:={tmp / 'ckpt'}", *params), env, tmp / "controller.log")
    processes = [controller]
    try:
        deadline = time.monotonic() + 60
        while "model mmqn-" not in controller.tail(50):
            assert controller.alive() and time.monotonic() < deadline, controller.tail()
            time.sleep(0.1)
        hil = Process("hil", mmqn_command(
            "hil", "--family", family, "--map-seed", str(map_seed), "--duration", f"{duration:g}",
            "--depth-size", "160x120", "--summary", str(tmp / "summary.json"), "--trace", str(tmp / "trace.csv"),
            "--wait", "60", *hil_args), env, tmp / "hil.log")
        processes.append(hil)
        yield domain, controller, hil
    finally:
        for p in reversed(processes):
            p.stop(grace_s=10.0)


def finish(tmp: Path, controller: Process, hil: Process, timeout: float = 150.0, poll=None) -> Run:
    checkpoints: list[dict] = []
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    while hil.wait(0.25) is None:
        assert time.monotonic() < deadline, f"mmqn hil still running after {timeout} s\n{hil.tail()}"
        found = _checkpoint_meta(tmp / "ckpt")
        if found is not None and found[0] not in seen:
            seen.add(found[0])
            checkpoints.append(found[1])
        if poll is not None:
            poll()
    assert hil.wait(1.0) == 0, f"mmqn hil failed\n{hil.tail(30)}\ncontroller:\n{controller.tail()}"
    controller.stop(grace_s=20.0)
    log = (tmp / "controller.log").read_text()
    summary = json.loads((tmp / "summary.json").read_text())
    return Run(summary, TRANSITION.findall(log), checkpoints, log, tmp)


def start_room_cycles(tmp: Path, duration: float, timeout: float = 150.0) -> tuple[Run, DockSite]:
    """rooms 10001 with its dock in the start room, the fast battery, low 0.85 and resume 0.9,
    learning on, for `duration` sim s: the cycle test's run (and the long run's). Exploring
    spends 5% of the pack between charges (about 20 sim s), so the robot is mostly still in
    the dock's room when it seeks: the learned policy finds no dock rooms away (docs/docking.md)."""
    family, seed = "rooms", 10_001
    wc = WorldConfig(family=family)
    placed = start_room_dock(generate_map(family, seed, wc.map), wc.robot.radius)
    assert placed is not None, "no wall in the start room takes a dock"
    dock_args = ("--dock-pose", format_pose((placed.x, placed.y, placed.yaw)))
    with docking_run(tmp, family, seed, duration, ("--battery-start", "0.87", *FAST_BATTERY, *dock_args),
                     ("-p", "battery_low:=0.85", "-p", "battery_resume:=0.9")) as (_, controller, hil):
        return finish(tmp, controller, hil, timeout), placed


def test_two_full_cycles_with_learning_continuous_across_charges(tmp_path):
    """The cycle and the learning state's continuity, not the search: the dock stands in the
    start room (as in `make demo`), since finding a dock rooms away is the learned policy's
    weak point (docs/docking.md) and would make this test about the seeker."""
    run, placed = start_room_cycles(tmp_path, 1200)
    path = [(a, b) for a, b, _, _ in run.transitions]
    cycle = [("EXPLORING", "LOW_BATTERY"), ("LOW_BATTERY", "SEEKING_DOCK"), ("SEEKING_DOCK", "DOCKING"),
             ("DOCKING", "CHARGING"), ("CHARGING", "UNDOCKING"), ("UNDOCKING", "EXPLORING")]
    text = " ".join(f"{a}>{b}" for a, b in path)
    assert text.count(" ".join(f"{a}>{b}" for a, b in cycle)) >= 2, f"fewer than two full cycles:\n{text}"
    assert all(battery != "unknown" for *_, battery in run.transitions), "every transition logs the battery"
    assert run.summary["docking"]["dockings"] >= 2

    # Learning state continuous across the charges: each pause's checkpoint has more policy steps,
    # more transitions in the replay and more updates than the one before; nothing restarts.
    paused = [m for m in run.checkpoints if m["runtime"]["reason"] == "learning paused"]
    assert len(paused) >= 3, [m["runtime"]["reason"] for m in run.checkpoints]
    steps = [m["controller"]["steps"] for m in paused]
    replay = [m["online"]["counters"]["transitions"] for m in paused]
    updates = [m["online"]["counters"]["updates"] for m in paused]
    assert steps == sorted(steps) and len(set(steps)) == len(steps), steps
    assert replay == sorted(replay) and len(set(replay)) == len(replay), replay
    assert updates == sorted(updates) and updates[-1] > updates[0], updates

    # No collision while docking, charging or undocking (within 1 m of the dock); exploration's
    # own collisions (a learning policy at epsilon near 1) are the learned policy's, reported.
    near = [p for p in run.summary["collision_points"] if math.hypot(p[0] - placed.x, p[1] - placed.y) < 1.0]
    assert near == [], f"collisions near the dock at {near}"
    print(f"cycles {text.count('DOCKING>CHARGING')}, collisions {run.summary['collisions']} "
          f"(none near the dock), steps {steps}, replay {replay}, wall {run.summary['wall_seconds']:.0f} s")


def test_no_dock_ends_in_human_assist_with_a_request(tmp_path):
    requests: list[str] = []
    with docking_run(tmp_path, "rooms", 10_000, 80, ("--no-dock", "--battery-start", "0.22", *FAST_BATTERY)) as (
            domain, controller, hil), ros_side(domain, "assist_watch") as side:
        qos = rclpy.qos.QoSProfile(depth=1, reliability=rclpy.qos.ReliabilityPolicy.RELIABLE,
                                   durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL)
        side.node.create_subscription(String, "/mmqn_controller/human_assist", lambda m: requests.append(m.data), qos)
        run = finish(tmp_path, controller, hil, poll=lambda: side.spin_for(0.05))
        side.spin_for(0.5)
    path = [(a, b) for a, b, _, _ in run.transitions]
    assert path[:3] == [("EXPLORING", "LOW_BATTERY"), ("LOW_BATTERY", "SEEKING_DOCK"),
                        ("SEEKING_DOCK", "HUMAN_ASSIST")], path
    assert run.transitions[2][2] == "battery critically low" and float(run.transitions[2][3]) <= 0.1
    assert any(r.startswith("HUMAN_ASSIST: battery critically low") for r in requests), requests
    assert "HUMAN_ASSIST" in run.summary["modes"] and run.summary["docking"]["dockings"] == 0
    trace = read_trace(tmp_path / "trace.csv")
    assert (trace[-50:, 1:3] == 0).all(), "HUMAN_ASSIST holds still"


def test_battery_messages_stop_and_the_robot_seeks_the_dock(tmp_path):
    with docking_run(tmp_path, "rooms", 10_000, 30, ("--fault", "battery:dead:10")) as (_, controller, hil):
        run = finish(tmp_path, controller, hil)
    assert [(a, b) for a, b, _, _ in run.transitions][:2] == [("EXPLORING", "LOW_BATTERY"),
                                                              ("LOW_BATTERY", "SEEKING_DOCK")], run.transitions
    assert run.transitions[0][3] == "unknown", "the battery went stale: unknown counts as low"
    assert "SEEKING_DOCK" in run.summary["modes"]


def test_a_seeded_trial_from_a_start_in_view_docks_aligned(tmp_path):
    """`mmqn dock-trials`' path, one attempt: the node and the stand-in over DDS, the robot
    started in view of the map's dock with the battery under battery_low."""
    from hil_sim.standin.dock_trials import TrialConfig, run_trials

    result = run_trials(TrialConfig(attempts=1, first_seed=3, duration_s=40.0), tmp_path)
    attempt = result["attempts"][0]
    assert attempt["docked"], (attempt, (tmp_path / "attempt003" / "controller.log").read_text()[-2000:])
    assert 0 < attempt["seconds"] < 40 and attempt["collisions"] == 0
    assert abs(attempt["lateral_m"]) < 0.05 and abs(attempt["heading_deg"]) < 10.0   # the contacts' tolerances
    assert result["summary"]["success_rate"] == 1.0


def long_run(duration: float, out: Path | None = None) -> dict:
    """The two-cycle test's set-up for `duration` sim s: cycles completed, dockings, human
    assists, collisions, the pause checkpoints' step and replay counts, each contact's
    alignment. `python -m tests.test_hil_docking 3600 models/docking_hil_longrun.json`."""
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="mmqn-longrun-"))
    run, placed = start_room_cycles(tmp, duration, timeout=max(150.0, duration))
    path = " ".join(f"{a}>{b}" for a, b, _, _ in run.transitions)
    paused = [m for m in run.checkpoints if m["runtime"]["reason"] == "learning paused"]
    result = {"sim_s": run.summary["sim_seconds"], "wall_s": run.summary["wall_seconds"],
              "cycles": path.count("UNDOCKING>EXPLORING"), "dockings": run.summary["docking"]["dockings"],
              "charging_entries": path.count("DOCKING>CHARGING"), "human_assist": path.count(">HUMAN_ASSIST"),
              "collisions": run.summary["collisions"],
              "near_dock_collisions": sum(math.hypot(p[0] - placed.x, p[1] - placed.y) < 1.0
                                          for p in run.summary["collision_points"]),
              "paused_steps": [m["controller"]["steps"] for m in paused],
              "paused_transitions": [m["online"]["counters"]["transitions"] for m in paused],
              "contacts": run.summary["docking"]["contacts"], "logs": str(tmp)}
    if out is not None:
        out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    import sys

    print(json.dumps(long_run(float(sys.argv[1]) if len(sys.argv) > 1 else 3600.0,
                              Path(sys.argv[2]) if len(sys.argv) > 2 else None)))
