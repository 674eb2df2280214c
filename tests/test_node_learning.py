"""`mmqn run --learning --checkpoint-dir D` as a process over DDS: on-demand checkpoint, pause
and resume, SIGTERM saves and exits 0 with the zero twist last, a restart resumes from it."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from std_srvs.srv import Trigger

from controller.ros import conversions as rc
from tests.ros_helpers import node_process, ros_side, unique_domain_id
from tests.test_node import NODE, Recorder, Sensors

pytestmark = pytest.mark.ros


def learner(status) -> dict[str, str]:
    values = rc.diagnostic_values(status)
    return {k[len("learner."):]: v for k, v in values.items() if k.startswith("learner.")} | \
        {"learning": values.get("learning", "")}


def reported(rec: Recorder, start: int, predicate) -> bool:
    return rec.diag_since(start, lambda s: predicate(learner(s)))


def test_checkpoints_over_ros_and_a_restart_resumes(tmp_path: Path):
    directory = tmp_path / "ckpt"
    args = ["run", "--seed", "0", "--learning", "--checkpoint-dir", str(directory)]
    domain = unique_domain_id()
    with ros_side(domain) as side:
        rec, sensors = Recorder(side), Sensors(side)
        with node_process(args, domain) as process:
            up = side.spin_until(lambda: reported(rec, 0, lambda v: v["learning"] == "True")
                                 or process.proc.poll() is not None, 40.0, every=sensors.publish)
            assert up and process.proc.poll() is None, process.output()

            saved = side.call(Trigger, f"{NODE}/save_checkpoint", Trigger.Request(), timeout=30.0)
            assert saved.success, saved.message
            assert Path(saved.message).parent == directory and (Path(saved.message) / "manifest.json").is_file()

            start = len(rec.diags)
            paused = side.call(Trigger, f"{NODE}/pause_learning", Trigger.Request())
            assert paused.success and "checkpoint" in paused.message, paused.message
            assert side.spin_until(lambda: reported(rec, start, lambda v: v["state"] == "paused"
                                                    and v["last_checkpoint"] != saved.message), 10.0,
                                   every=sensors.publish), [learner(s) for s in rec.diags[-2:]]
            assert side.call(Trigger, f"{NODE}/resume_learning", Trigger.Request()).success
            start = len(rec.diags)
            assert side.spin_until(lambda: reported(rec, start, lambda v: v["learning"] == "True"), 5.0,
                                   every=sensors.publish)

            moving = len(rec.cmds)
            assert side.spin_until(lambda: rec.moving_since(moving), 10.0, every=sensors.publish)
            process.signal(signal.SIGTERM)
            side.spin_until(lambda: process.proc.poll() is not None, 60.0, every=sensors.publish)
            out = process.output()
            assert process.wait(timeout=1.0) == 0, out
            side.spin_for(0.3)
            assert rec.cmds[-1][1], "the last cmd_vel is not the shutdown's zero twist"
            assert "shutdown checkpoint saved" in out and "Traceback" not in out, out
            last = (directory / "latest").read_text().strip()

        start = len(rec.diags)
        with node_process(args, domain) as process:
            resumed = side.spin_until(lambda: reported(rec, start, lambda v: v["restored_from"].endswith(last))
                                      or process.proc.poll() is not None, 40.0, every=sensors.publish)
            out = process.output()
            assert resumed and process.proc.poll() is None, out
            assert f"{last} loaded" in out and "resumed from checkpoint" in out, out
            process.signal(signal.SIGINT)
            side.spin_until(lambda: process.proc.poll() is not None, 60.0, every=sensors.publish)
            assert process.wait(timeout=1.0) == 0, process.output()
