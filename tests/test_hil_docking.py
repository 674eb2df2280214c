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
                params: tuple[str, ...] = (), learning: bool = True) -> Iterator[tuple[int, Process, Process]]:
    domain = unique_domain_id()
    env = ros_environment(domain)
    controller = Process("controller", mmqn_command(
        "run", "--model", str(REPO_MODEL), "--seed", "0", "--ros-args", "-p", "use_sim_time:=true",
        "-p", f"learning:={str(learning).lower()}", "-p", f"checkpoint_dir:={tmp / 'ckpt'}", *params), env,
        tmp / "controller.log")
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


DOCKS = ("start_room", "map", "map_defaults")


def cycles(tmp: Path, duration: float, dock: str = "start_room", timeout: float = 150.0,
           stop_after: int | None = None) -> tuple[Run, DockSite]:
    """rooms 10001, the fast battery, low 0.85 and resume 0.9, learning on, for `duration` sim s:
    the cycle test's run (and the long run's). `dock` "start_room": the dock stood in the start
    room, the robot at the map's start; "map": the map's own dock, the robot starting on it
    (`--start docked`), so it undocks knowing where home is. Exploring spends 5% of the pack
    between charges (about 20 sim s), so with the start-room dock the robot is mostly still in
    the dock's room when it seeks: the learned policy finds no dock rooms away (docs/docking.md).
    `stop_after`: end the run at that many charge cycles (`--stop-after-cycles`)."""
    family, seed = "rooms", 10_001
    wc = WorldConfig(family=family)
    grid = generate_map(family, seed, wc.map)
    params: tuple[str, ...] = ("-p", "battery_low:=0.85", "-p", "battery_resume:=0.9")
    battery: tuple[str, ...] = ("--battery-start", "0.87", *FAST_BATTERY)
    if dock == "map_defaults":
        # The controller's own thresholds (low 0.2, resume 0.95) and a 30x pack: about 220 s of
        # exploring from 0.95 to 0.2, but only ~32 s of driving from 0.2 to the critical 0.1, so
        # a trip home from rooms away needs the energy estimate to start it early enough.
        placed, dock_args = grid.dock, ("--start", "docked")
        params, battery = (), ("--battery-start", "0.96", "--battery-drain-scale", "30", "--battery-charge-scale", "60")
    elif dock == "map":
        placed, dock_args = grid.dock, ("--start", "docked")
    else:
        found = start_room_dock(grid, wc.robot.radius)
        assert found is not None, "no wall in the start room takes a dock"
        placed, dock_args = found, ("--dock-pose", format_pose((found.x, found.y, found.yaw)))
    if stop_after is not None:
        dock_args = (*dock_args, "--stop-after-cycles", str(stop_after))
    with docking_run(tmp, family, seed, duration, (*battery, *dock_args), params) as (_, controller, hil):
        return finish(tmp, controller, hil, timeout), placed


def test_five_full_cycles_with_learning_continuous_across_charges(tmp_path):
    """The cycle and the learning state's continuity across charges, with the map's own dock
    rooms away: the robot starts on it, undocks knowing where home is, and goes home along its
    trail each time (docs/docking.md, Homing). The run ends at its fifth cycle (about 290 sim s,
    a minute of wall time here; 1,200 sim s is a backstop): the on-robot learner's first update
    comes after 300 transitions, about the fourth cycle's."""
    run, placed = cycles(tmp_path, 1200, "map", timeout=220.0, stop_after=5)
    path = [(a, b) for a, b, _, _ in run.transitions]
    cycle = [("EXPLORING", "LOW_BATTERY"), ("LOW_BATTERY", "SEEKING_DOCK"), ("SEEKING_DOCK", "DOCKING"),
             ("DOCKING", "CHARGING"), ("CHARGING", "UNDOCKING"), ("UNDOCKING", "EXPLORING")]
    text = " ".join(f"{a}>{b}" for a, b in path)
    assert text.count(" ".join(f"{a}>{b}" for a, b in cycle)) >= 5, f"fewer than five full cycles:\n{text}"
    assert run.summary["docking"]["charge_cycles"] == 5 and run.summary["status"] == "completed", run.summary["docking"]
    assert run.summary["sim_seconds"] < 1200 - 1, "the run went to its backstop, not its fifth cycle"
    assert all(battery != "unknown" for *_, battery in run.transitions), "every transition logs the battery"
    assert run.summary["docking"]["dockings"] >= 5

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


def test_a_docked_start_charges_and_a_robot_far_from_home_is_sent_home(tmp_path):
    """`--start docked`: on the map's own dock, charging from the first tick. `--send-home-far 2`:
    once the robot is outside the dock's room and 2 m of free path away, the pack drops to
    0.18 and the controller, seeing a low battery there, seeks; the summary's `homing` says
    when, where and how far home was. The battery starts above battery_resume, so a controller
    that sees the charge undocks at once; learning off: the shipped policy leaves the room."""
    from hil_sim.world.dock_site import docked_pose

    # rooms 9972 (a validation map): the shipped policy leaves the dock's room there within a minute;
    # on rooms 10000 it circles the dock's corridor (docs/docking.md, What limits it).
    with docking_run(tmp_path, "rooms", 9972, 60, ("--start", "docked", "--battery-start", "0.96",
                                                   "--send-home-far", "2"), learning=False) as (_, controller, hil):
        run = finish(tmp_path, controller, hil)
    s, grid = run.summary, generate_map("rooms", 9972)
    assert s["start"] == "docked" and s["start_pose"] == pytest.approx(docked_pose(grid.dock, 0.175), abs=1e-3)
    d = s["docking"]
    assert d["dock_placed"] == "map" and d["contacts"][0]["t"] == 0.0 and d["docked_s"] >= 0.2, d
    h = s["homing"]
    assert h["sent_home"] and h["outside_dock_room"] and h["rooms_away"] >= 1, h
    assert h["shortest_path_m"] >= 2.0 and h["driven_m"] > 0 and h["battery_set"] == pytest.approx(0.18)
    low = [tr for tr in s["mode_transitions"] if tr["to"] == "LOW_BATTERY"]
    assert low and low[0]["t"] >= h["sent_home_at_s"] and low[0]["battery"] <= 0.181, (low, h)
    assert d["battery_min"] < 0.18 < 0.96 <= d["battery_max"]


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
    # The reason says which step of the seek failed: exploring, since no dock was ever seen.
    assert run.transitions[2][2].startswith("battery critically low while exploring for the dock")
    assert float(run.transitions[2][3]) <= 0.1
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


def seek_times(transitions: list[dict]) -> list[float | None]:
    """Each seek's sim seconds from SEEKING_DOCK entry to the CHARGING that ends it (None: it
    ended otherwise, or the run did); a DOCKING that fell back to seeking is the same seek."""
    times: list[float | None] = []
    started = None
    for tr in sorted(transitions, key=lambda tr: tr["t"]):
        if tr["to"] == "SEEKING_DOCK" and started is None:
            started = tr["t"]
        elif started is not None and tr["to"] == "CHARGING":
            times.append(round(tr["t"] - started, 1))
            started = None
        elif started is not None and tr["to"] in ("HUMAN_ASSIST", "SAFE_STOP"):
            times.append(None)
            started = None
    return times + ([None] if started is not None else [])


def test_seek_times_run_from_the_seek_to_the_charge():
    t = [{"t": 10.0, "to": "SEEKING_DOCK"}, {"t": 20.0, "to": "DOCKING"}, {"t": 25.0, "to": "SEEKING_DOCK"},
         {"t": 40.0, "to": "DOCKING"}, {"t": 50.5, "to": "CHARGING"}, {"t": 90.0, "to": "SEEKING_DOCK"},
         {"t": 95.0, "to": "HUMAN_ASSIST"}, {"t": 99.0, "to": "SEEKING_DOCK"}]
    assert seek_times(t) == [40.5, None, None]


def test_a_far_trial_starts_on_the_dock_and_reports_its_trip_home(tmp_path):
    """`mmqn dock-trials --start far`'s path, one short attempt (2 m instead of 6, 60 sim s):
    the stand-in's options for a far attempt are accepted, the robot is sent home, and the
    attempt and the study report the homing figures. Not the success rate: the lead's far
    trials measure that (docs/docking.md)."""
    from hil_sim.standin.dock_trials import TrialConfig, TrialStart, run_trials

    kept = tmp_path / "kept"
    result = run_trials(TrialConfig(attempts=1, first_seed=0, duration_s=60.0, start=TrialStart.FAR,
                                    send_home_m=2.0, map_seed=9972), tmp_path / "work", keep_failed=kept)
    attempt, summary = result["attempts"][0], result["summary"]
    assert attempt["sent_home"] and attempt["result"] in ("docked", "ended", "human_assist"), attempt
    assert attempt["shortest_path_m"] >= 2.0 and attempt["rooms_away"] >= 1 and attempt["path_ratio"] > 0
    assert summary["attempts"] == 1 and summary["sent_home"] == 1 and summary["not_sent_home"] == 0
    assert {"docked", "collisions", "human_assist", "time_to_dock_s", "path_ratio"} <= set(summary)
    assert result["config"]["start"] == "far" and result["config"]["duration_s"] == 60.0
    assert (tmp_path / "work" / "attempt000" / "trajectory.png").is_file()
    assert (kept / "attempt000" / "summary.json").is_file() == (not attempt["docked"])


def long_run(duration: float, out: Path | None = None, dock: str = "start_room") -> dict:
    """The two-cycle test's set-up for `duration` sim s: cycles completed, dockings, human
    assists, collisions, the pause checkpoints' step and replay counts, each contact's
    alignment, each seek's time to CHARGING. `python -m tests.test_hil_docking 3600
    models/docking_hil_longrun.json [map]` (the last: the map's own dock, started on it)."""
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="mmqn-longrun-"))
    run, placed = cycles(tmp, duration, dock, timeout=max(150.0, duration))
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
              "contacts": run.summary["docking"]["contacts"], "dock": dock,
              "seek_s": seek_times(run.summary["mode_transitions"]), "logs": str(tmp)}
    if out is not None:
        out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    import sys

    dock = sys.argv[3] if len(sys.argv) > 3 else "start_room"
    assert dock in DOCKS, f"dock {dock!r}: expected one of {DOCKS}"
    print(json.dumps(long_run(float(sys.argv[1]) if len(sys.argv) > 1 else 3600.0,
                              Path(sys.argv[2]) if len(sys.argv) > 2 else None, dock)))
