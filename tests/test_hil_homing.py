"""HIL homing: `mmqn run` against `mmqn hil` over DDS, lockstep, the drifted odometry on (the
stand-in's default). The robot starts on the map's own dock, undocks, explores, and is sent home
once outside the dock's room and 6 m of free path away (`--send-home-far 6`), with the far
trials' battery: 300 s of driving from 0.18 to the critical 0.10 (docs/docking.md). rooms 9972,
a validation map (training seed), so the trials' held-out maps stay unseen."""

from __future__ import annotations

import json
import re
import signal
import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("pybullet")

from hil_sim.standin.far_trials import far_hil_args
from hil_sim.standin.launch import REPO_MODEL, Process, mmqn_command, ros_environment
from tests.test_hil_docking import docking_run, finish

pytestmark = [pytest.mark.hil, pytest.mark.timeout(300)]

MAP = ("rooms", 9972)
FAR = ("--start", "docked", "--battery-start", "0.96", "--send-home-far", "6", "--stop-after-homing",
       "--battery-drain-scale", "2.36308")


def _after(summary: dict, mode: str) -> list[dict]:
    sent = summary["homing"]["sent_home_at_s"]
    return [t for t in summary["mode_transitions"] if t["to"] == mode and t["t"] >= sent]


def test_sent_home_from_another_room_with_drifting_odometry_the_robot_docks(tmp_path):
    with docking_run(tmp_path, *MAP, 700, FAR, learning=False) as (_, controller, hil):
        run = finish(tmp_path, controller, hil, timeout=240)
    s = run.summary
    h = s["homing"]
    assert h["sent_home"] and h["outside_dock_room"] and h["shortest_path_m"] >= 6.0, h
    assert s["odometry"]["drift_scale"] == 1.0 and s["odometry"]["final_error_m"] > 0.0
    assert _after(s, "CHARGING") and not _after(s, "HUMAN_ASSIST"), s["mode_transitions"]
    assert s["collisions"] == 0, s["collision_points"]
    assert not any("unreliable" in n for n in s["controller_notes"]["place.fallback"]), s["controller_notes"]
    print(f"home in {h['seek_s']['charging']} s, {h['driven_m']} m driven for {h['shortest_path_m']} m, "
          f"odometry {s['odometry']['final_error_m']} m off")


def test_odometry_freezing_mid_seek_falls_back_and_never_collides(tmp_path):
    """Five seconds after the robot is sent home the odometry freezes for good (fresh stamps,
    the same pose): the controller sees the robot commanded to move and odometry still, marks
    the place memory unreliable, warns, and explores for the dock instead. The pack holds 100 s
    of driving after the event, not the far trials' 300: a search that does not find the dock
    ends in HUMAN_ASSIST sooner, and the run with it."""
    freeze = tuple(far_hil_args(6.0, 0.96, 100.0))
    with docking_run(tmp_path, *MAP, 700, (*freeze, "--fault", "odom:freeze:home+5-2000"),
                     learning=False) as (_, controller, hil):
        run = finish(tmp_path, controller, hil, timeout=240)
    s = run.summary
    notes = s["controller_notes"]
    assert any("odometry frozen" in n for n in notes["odometry.warn"]), notes
    assert any("place memory unreliable: odometry frozen" in n for n in notes["place.fallback"]), notes
    ended = _after(s, "CHARGING") + _after(s, "HUMAN_ASSIST")
    assert ended, s["mode_transitions"]
    if ended[0]["to"] == "HUMAN_ASSIST":
        assert "while exploring for the dock" in ended[0]["reason"], ended[0]
    assert s["collisions"] == 0, s["collision_points"]


def test_a_controller_killed_mid_way_home_and_restarted_from_its_checkpoint_gets_home(tmp_path):
    """SIGKILL (a power cut to the controller's board; the base driver and its odometry run on)
    once the robot is seeking, then `mmqn run` again on the same checkpoint directory: the
    LOW_BATTERY pause checkpoint holds the trail, odometry continues it, and the robot goes home."""
    restarted: dict[str, Process] = {}
    # Learning on (a checkpoint is written only then): its exploring differs, so home is 4 m here.
    far = tuple("4" if a == "6" else a for a in FAR)
    with docking_run(tmp_path, *MAP, 1200, far, learning=True) as (domain, controller, hil):
        def poll() -> None:
            if restarted or "-> SEEKING_DOCK" not in (tmp_path / "controller.log").read_text():
                return
            time.sleep(2.0)                               # a few ticks into the way home
            controller.signal(signal.SIGKILL)
            controller.wait(10.0)
            restarted["controller"] = Process("controller2", mmqn_command(
                "run", "--model", str(REPO_MODEL), "--seed", "1", "--ros-args", "-p", "use_sim_time:=true",
                "-p", "learning:=true", "-p", f"checkpoint_dir:={tmp_path / 'ckpt'}"), ros_environment(domain),
                tmp_path / "controller2.log")
        try:
            deadline = time.monotonic() + 240
            while hil.wait(0.25) is None:
                assert time.monotonic() < deadline, hil.tail()
                poll()
            assert hil.wait(1.0) == 0, hil.tail(30)
        finally:
            if restarted:
                restarted["controller"].stop(grace_s=20.0)
    assert restarted, f"the robot was never seeking: {(tmp_path / 'controller.log').read_text()[-3000:]}"
    log = (tmp_path / "controller2.log").read_text()
    assert re.search(r"restored|resum", log, re.IGNORECASE), log[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert _after(s, "CHARGING") and not _after(s, "HUMAN_ASSIST"), s["mode_transitions"]
    assert s["collisions"] == 0, s["collision_points"]
    assert not any("after the restart" in n for n in s["controller_notes"]["place.fallback"]), s["controller_notes"]
