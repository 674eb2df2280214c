"""HIL tests: the real controller node (`mmqn run`) against the pybullet stand-in (`mmqn hil`),
two processes over DDS, each test in a ROS domain of its own, every process ended by the test.

Lockstep unless said otherwise, with a 160 x 120 depth image (rendered at that size): the
topics, conversions and timing paths are those of 640 x 480, at a fraction of the CPU.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("pybullet")

from controller.ros.dds_profile import FASTDDS_PROFILE, USER_VARIABLES
from hil_sim.standin.baseline import reactive_baseline
from hil_sim.standin.launch import (
    Process,
    controller_command,
    mmqn_command,
    ros_environment,
)
from hil_sim.standin.summary import read_trace
from tests.ros_helpers import ros_side, unique_domain_id

pytestmark = [pytest.mark.hil, pytest.mark.timeout(240)]

MAP = ("rooms", 10_000)          # held out from training; the demo's map
PERIOD = 0.2                     # control_rate_hz 5 (the controller's default)
SENSOR_TIMEOUT = 0.5             # sensor_timeout_s (the controller's default)
START = 1.0                      # the stand-in's first sim time


def start_controller(env: dict[str, str], log: Path, timeout: float = 60.0) -> Process:
    """`mmqn run` with use_sim_time, returned once the node is up (its model loaded)."""
    controller = Process(log.stem, controller_command(), env, log)
    deadline = time.monotonic() + timeout
    while "model mmqn-" not in controller.tail(50):
        if not controller.alive() or time.monotonic() > deadline:
            controller.stop()
            pytest.fail(f"mmqn run did not come up:\n{controller.tail()}")
        time.sleep(0.1)
    return controller


@dataclass
class Session:
    domain: int
    env: dict[str, str]
    tmp: Path
    hil: Process
    controller: Process
    processes: list[Process]

    def restart_controller(self) -> Process:
        self.controller = start_controller(self.env, self.tmp / f"controller{len(self.processes)}.log")
        self.processes.append(self.controller)
        return self.controller

    def finish(self, timeout: float = 180.0) -> tuple[dict, np.ndarray]:
        """Wait for the stand-in to end its run; its summary and cmd_vel trace."""
        rc = self.hil.wait(timeout)
        assert rc == 0, f"mmqn hil: status {rc}\n{self.hil.tail(30)}\ncontroller:\n{self.controller.tail()}"
        summary = json.loads((self.tmp / "summary.json").read_text())
        return summary, read_trace(self.tmp / "trace.csv")


@contextmanager
def hil_session(tmp_path: Path, *hil_args: str, duration: float) -> Iterator[Session]:
    """The controller first (up and subscribed), then the stand-in; both always ended."""
    domain = unique_domain_id()
    env = ros_environment(domain)
    argv = mmqn_command("hil", "--family", MAP[0], "--map-seed", str(MAP[1]), "--duration", f"{duration:g}",
                        "--depth-size", "160x120", "--summary", str(tmp_path / "summary.json"),
                        "--trace", str(tmp_path / "trace.csv"), "--wait", "60", *hil_args)
    processes: list[Process] = []
    try:
        processes.append(start_controller(env, tmp_path / "controller.log"))
        processes.append(Process("hil", argv, env, tmp_path / "hil.log"))
        yield Session(domain, env, tmp_path, processes[1], processes[0], processes)
    finally:
        for p in reversed(processes):
            p.stop(grace_s=10.0)


def window(trace: np.ndarray, start: float, end: float) -> np.ndarray:
    """cmd_vel rows whose sim time t (since the run began) is in [start, end)."""
    t = trace[:, 0] - START
    return trace[(t >= start - 1e-6) & (t < end - 1e-6)]


def test_explores_a_heldout_map_beyond_the_reactive_baseline_without_collision(tmp_path):
    """Three sim minutes with the shipped model; the reactive rule on the same map, start and
    steps is the bar. Also the one test that records: the MCAP holds what Foxglove needs."""
    duration = 180.0
    with hil_session(tmp_path, "--record", str(tmp_path / "run.mcap"), "--png", str(tmp_path / "t.png"),
                     duration=duration) as s:
        summary, _ = s.finish()
    baseline = reactive_baseline(MAP[0], MAP[1], round(duration / PERIOD))
    assert summary["status"] == "completed" and summary["sim_seconds"] == pytest.approx(duration)
    assert summary["cmd_vel"]["count"] >= 0.98 * duration / PERIOD and summary["cmd_vel"]["non_finite"] == 0
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"

    from mcap_ros2.reader import read_ros2_messages

    messages = list(read_ros2_messages(str(tmp_path / "run.mcap")))
    topics = {m.channel.topic for m in messages}
    assert {"cmd_vel", "odom", "ir/left", "ir/center", "ir/right", "battery_state", "bumper",
            "/mmqn_controller/mode", "diagnostics", "depth/image_preview"} <= topics

    # Odometry drifts by default, in the odom frame: it starts at the origin (REP 105), not the map's start.
    first_odom = next(m.ros_msg for m in messages if m.channel.topic == "odom")
    assert (first_odom.pose.pose.position.x, first_odom.pose.pose.position.y) == (0.0, 0.0)
    odom, driven = summary["odometry"], sum(seg["distance_m"] for seg in summary["path_segments"])
    assert odom["drift_scale"] == 1.0 and odom["distance_m"] == pytest.approx(driven, rel=0.05)
    assert 0.0 < odom["final_error_m"] <= odom["max_error_m"] < 0.1 * driven + 0.5, odom

    # The heartbeat runs on the node's clock: at least one diagnostics message per simulated second.
    stamps = np.array(sorted(m.ros_msg.header.stamp.sec + m.ros_msg.header.stamp.nanosec * 1e-9
                             for m in messages if m.channel.topic == "diagnostics"))
    gaps = np.diff(stamps)
    assert gaps.max() <= 1.0 + PERIOD + 1e-6, f"diagnostics gap {gaps.max():.2f} sim s at t = " \
        f"{stamps[int(np.argmax(gaps))] - START:.1f} s"
    assert stamps[0] - START < 1.0 + PERIOD and stamps[-1] - START > duration - 1.0 - PERIOD, stamps[[0, -1]]

    assert summary["collisions"] == 0, f"collisions at {summary['collision_points']}"
    assert summary["coverage"] > baseline.coverage, (
        f"coverage {summary['coverage']:.2%} (model {summary['model_id']}) is not above the reactive "
        f"baseline's {baseline.coverage:.2%} on {MAP[0]} {MAP[1]}, {round(duration / PERIOD)} steps")


def test_sensor_silence_stops_the_robot_and_motion_resumes(tmp_path):
    """Depth and IR go silent for 10 s: zero cmd_vel within sensor_timeout_s + one period,
    for as long as the silence lasts; motion again once data returns."""
    with hil_session(tmp_path, "--fault", "depth:dropout:20-30", "--fault", "ir:dropout:20-30", duration=40) as s:
        _, trace = s.finish()
    before, silent = window(trace, 10, 20), window(trace, 20 + SENSOR_TIMEOUT + PERIOD, 30)
    assert np.abs(before[:, 1:3]).sum() > 0, "the robot did not move before the silence"
    assert len(silent) >= 0.95 * (30 - 20.7) / PERIOD
    moving = silent[(silent[:, 1] != 0) | (silent[:, 2] != 0)]
    assert len(moving) == 0, f"non-zero cmd_vel during the silence at sim t = {moving[:, 0] - START}"
    after = window(trace, 30, 40)
    resumed = after[(after[:, 1] != 0) | (after[:, 2] != 0)]
    assert len(resumed) > 0 and resumed[0, 0] - START < 30 + 2.0, "motion did not resume within 2 s"


def test_nan_and_inf_floods_never_give_a_non_finite_or_forward_command(tmp_path):
    """32FC1 depth (16UC1 cannot carry NaN or Inf) and IR flooded with NaN, then with +Inf."""
    with hil_session(tmp_path, "--depth-encoding", "32FC1", "--fault", "depth:nan:10-25", "--fault", "ir:nan:10-25",
                     "--fault", "depth:inf:30-45", "--fault", "ir:inf:30-45", duration=50) as s:
        summary, trace = s.finish()
    assert summary["cmd_vel"]["non_finite"] == 0 and np.isfinite(trace[:, 1:3]).all()
    assert (window(trace, 0, 10)[:, 1] > 0).any(), "the robot never drove forward before the floods"
    failures = []
    for name, start, end in (("NaN", 10, 25), ("Inf", 30, 45)):
        flood = window(trace, start + PERIOD, end)
        forward = flood[flood[:, 1] > 0]
        if len(forward):
            failures.append(f"{name} flood {start}-{end} s: {len(forward)} forward commands of {len(flood)}, "
                            f"sim t {forward[0, 0] - START:.1f}-{forward[-1, 0] - START:.1f} s")
    assert not failures, "; ".join(failures)


def test_incompatible_qos_is_reported_on_diagnostics(tmp_path):
    """A publisher can never be incompatible with the node's sensor subscriptions (best effort,
    volatile, no deadline, automatic liveliness: the most lenient request there is), so a
    strict depth publisher must just work; what can be incompatible is a consumer of the
    node's own topics: a base driver that asks for a latched (transient-local) cmd_vel."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Twist
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )
    from sensor_msgs.msg import Image

    from controller.ros import conversions as rc

    with hil_session(tmp_path, duration=120) as s, ros_side(s.domain, "qos_probe") as side:
        statuses = []
        side.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: statuses.extend(m.status), 50)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        side.node.create_subscription(Twist, "cmd_vel", lambda _m: None, latched)
        strict = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL,
                            deadline=Duration(seconds=0.1), liveliness=LivelinessPolicy.MANUAL_BY_TOPIC)
        side.node.create_publisher(Image, "depth/image_raw", strict)   # never publishes: only its QoS matters

        def problems() -> dict[str, str]:
            merged: dict[str, str] = {}
            for status in statuses:
                merged.update({k: v for k, v in rc.diagnostic_values(status).items() if k.startswith("problems.")})
            return merged

        assert side.spin_until(lambda: "problems.qos.cmd_vel" in problems(), timeout=60), \
            f"no incompatible-QoS report on diagnostics; problems seen: {problems()}"
        found = problems()
        assert "incompatible" in found["problems.qos.cmd_vel"]
        assert not any("depth" in k for k in found), f"a strict depth publisher was reported: {found}"
        side.spin_for(1.0)
        s.hil.signal(signal.SIGINT)
        summary, _ = s.finish()
    assert summary["status"] == "interrupted" and summary["cmd_vel"]["count"] > 0


def test_controller_sigkill_and_restart_drives_again(tmp_path):
    """SIGKILL the controller mid-run: the base stops on its watchdog, lockstep steps on by
    timeouts; a new controller process picks up the topics and drives the robot again."""
    from rosgraph_msgs.msg import Clock

    with hil_session(tmp_path, "--lockstep-timeout", "1.0", duration=600) as s, ros_side(s.domain, "watch") as side:
        clock = [0.0]
        side.node.create_subscription(Clock, "/clock", lambda m: clock.__setitem__(0, m.clock.sec + m.clock.nanosec
                                                                                   * 1e-9), 10)
        assert side.spin_until(lambda: clock[0] >= START + 10.0, timeout=60), f"no progress: /clock {clock[0]}"
        s.controller.kill()
        killed_at = clock[0]
        assert side.spin_until(lambda: clock[0] >= killed_at + 1.0, timeout=30), "lockstep stalled on the dead node"
        s.restart_controller()
        assert side.spin_until(lambda: clock[0] >= killed_at + 20.0, timeout=60), "no progress after the restart"
        s.hil.signal(signal.SIGTERM)
        summary, trace = s.finish()
    assert summary["status"] == "interrupted"
    assert summary["lockstep_timeouts"] >= 1, "the stand-in never waited for the killed controller"
    gaps = np.diff(trace[:, 0])
    outage = int(np.argmax(gaps))
    assert gaps[outage] >= 3 * PERIOD - 1e-6, "no gap in cmd_vel while the controller was dead"
    after = trace[outage + 1:]
    moving = after[(after[:, 1] != 0) | (after[:, 2] != 0)]
    assert len(moving) > 10, f"the restarted controller did not drive: {len(moving)} non-zero commands"
    travelled = np.hypot(*(after[-1, 3:5] - after[0, 3:5])) + np.abs(np.diff(after[:, 5])).sum()
    assert travelled > 0.2, "the robot did not move after the restart"


@pytest.mark.xdist_group("wall_clock")   # real time: never beside the test that loads every core
def test_sensors_at_twice_their_rate_the_loop_holds_its_rate(tmp_path):
    """Real time, every sensor at twice its driver's rate (depth 60 Hz, IR 40 Hz, ...): the node
    answers the control ticks its clock reaches (5 Hz) with one cmd_vel each, never two.

    Which ticks /clock reaches is the stand-in's doing: on a busy machine it falls behind wall
    time and its /clock steps over whole periods, which no controller can tick on. So the bar is
    the periods of the /clock this test saw, not commands per wall-clock second."""
    from rosgraph_msgs.msg import Clock

    duration = 15.0
    with hil_session(tmp_path, "--clock", "realtime", "--rate-scale", "2", duration=duration) as s, \
            ros_side(s.domain, "clock_watch") as side:
        seen: list[float] = []
        side.node.create_subscription(Clock, "/clock", lambda m: seen.append(m.clock.sec + m.clock.nanosec * 1e-9),
                                      100)
        side.spin_until(lambda: not s.hil.alive(), timeout=120)
        summary, trace = s.finish(timeout=30)
    steady = trace[trace[:, 0] - START > 3.0]           # after discovery
    clock = np.array(seen)
    reached = np.unique(np.floor(clock[clock - START > 3.0] / PERIOD + 1e-6).astype(int))
    assert len(reached) >= 0.5 * (duration - 3.0) / PERIOD, f"/clock reached {len(reached)} periods"
    # One command a tick: the controller's timer fires once for each period /clock crosses. The
    # trace stamps a command with the sim time the stand-in takes it at, so a stand-in held off
    # its core takes the commands of a few ticks at once, under one period's stamp (seen with a
    # test beside it): so the bar is the count, give or take a command from before the window.
    assert len(steady) <= len(reached) + 2, f"{len(steady)} commands for {len(reached)} periods: more than one a tick"
    assert len(steady) >= 0.9 * len(reached), f"{len(steady)} commands for {len(reached)} periods /clock reached"
    assert not math.isnan(summary["control_period_wall_s"]["p50"])


@pytest.mark.xdist_group("wall_clock")   # it loads every core: never beside the real-time test
def test_a_hand_started_pair_on_busy_cores_never_stops_on_stale_depth(tmp_path):
    """docs/hil.md's two commands as a user types them, in one private domain with no Fast DDS
    variable set (so each applies the shipped profile itself), 640 x 480 depth (`mmqn hil`'s
    default) and every core kept busy by spin loops: 60 simulated seconds without a `depth
    stale` stop. Without the profile, such frames go over fragmented UDP and whole ones are lost."""
    env = {k: v for k, v in ros_environment(unique_domain_id()).items() if k not in USER_VARIABLES}
    spin = [sys.executable, "-c", "while True: pass"]
    spinners: list[subprocess.Popen] = []
    processes: list[Process] = []
    try:
        spinners = [subprocess.Popen(spin, stdin=subprocess.DEVNULL) for _ in range(os.cpu_count() or 2)]
        processes.append(Process("run", mmqn_command("run", "--use-sim-time"), env, tmp_path / "run.log"))
        deadline = time.monotonic() + 90
        while "model mmqn-" not in processes[0].tail(50):
            assert processes[0].alive() and time.monotonic() < deadline, f"mmqn run did not come up:\n" \
                f"{processes[0].tail()}"
            time.sleep(0.2)
        processes.append(Process("hil", mmqn_command("hil", "--clock", "lockstep", "--duration", "60", "--summary",
                                                     str(tmp_path / "summary.json")), env, tmp_path / "hil.log"))
        rc = processes[1].wait(200)
        assert rc == 0, f"mmqn hil: status {rc}\n{processes[1].tail(30)}"
    finally:
        for p in reversed(processes):
            p.stop(grace_s=10.0)
        for spinner in spinners:
            spinner.kill()
            spinner.wait()
    run_log, hil_log = ((tmp_path / f"{name}.log").read_text() for name in ("run", "hil"))
    for log in (run_log, hil_log):
        assert f"Fast DDS profile: {FASTDDS_PROFILE}, the shipped one" in log, log[:2000]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["sim_seconds"] == pytest.approx(60.0)
    assert summary["depth"]["size"] == [640, 480], summary["depth"]
    stale = [t for t in summary["mode_transitions"] if t["to"] == "SAFE_STOP" and "stale" in t["reason"]]
    assert not stale, f"stale-sensor stops: {stale}"
    assert "stale" not in run_log, [line for line in run_log.splitlines() if "stale" in line]
