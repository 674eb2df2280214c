"""A collision loop, reproduced and gone (training/long_run.py drives the controller itself).

A thin post (3 cm) close in front of the robot, just left of the centre IR beam and inside the
camera's first half metre (its minimum range): no sensor sees it. Driving forward, the body hits it; the bumper fires,
the robot backs off 0.1 m and, without the contact memory, drives into the same post again
every eight steps. With it (the default), the contact is kept and forward is vetoed until the
robot has turned clear: one contact.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.policy.onnx_policy import QPolicy
from hil_sim.world.config import WorldConfig
from hil_sim.world.grid import Box
from hil_sim.world.physics import World
from tests.worlds import box_room
from training.long_run import Contact, LongRunConfig, MapRun, drive

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "mmqn.onnx"
START = (1.5, 2.0, 0.0)
POST = (START[0] + 0.45, START[1] + 0.04)      # 0.35 m from the lens, 2.5 cm left of the centre beam


def post_world() -> World:
    grid = box_room(extra=(Box(*POST, 0.015, 0.015, 0.8),))
    return World(WorldConfig(), replace(grid, start=START))


def at_post(contacts: tuple[Contact, ...]) -> list[Contact]:
    return [c for c in contacts if math.hypot(c.x - POST[0], c.y - POST[1]) < 0.1]


def run(model: Path, config: ControllerConfig, steps: int, start_yaw: float = 0.0) -> tuple[Contact, ...]:
    world = post_world()
    try:
        world.reset_robot((START[0], START[1], start_yaw))
        controller = Controller(config, QPolicy.load(model, config.expected_contract()),
                                np.random.default_rng(1), world.time)
        return drive(world, controller, steps, np.random.default_rng(0))
    finally:
        world.close()


def test_the_post_is_in_no_sensors_view():
    world = post_world()
    try:
        ir = world.ir(np.random.default_rng(0))
        true, depth = world.true_depth(80, 60), world.depth(np.random.default_rng(0))
    finally:
        world.close()
    assert np.all(np.isposinf(ir)), ir                      # the room's walls are beyond the IR's range
    assert float(np.nanmin(true)) < 0.5                     # the post is there, in front of the lens ...
    assert float(np.nanmin(depth)) > 1.0                    # ... and the camera reports only the walls


def test_without_the_contact_memory_the_robot_loops_on_the_post_and_with_it_hits_it_once(forward_model):
    cfg = LongRunConfig()
    loop = run(forward_model, ControllerConfig(contact_memory_s=0.0), 150)
    assert len(at_post(loop)) >= 5, loop                                # the loop: the same post again and again
    assert MapRun("box", 0, 150, 0.0, loop).repeats(cfg.same_place_m, cfg.repeat_window_s) >= 4
    fixed = run(forward_model, ControllerConfig(), 150)
    assert len(at_post(fixed)) == 1, fixed
    assert MapRun("box", 0, 150, 0.0, fixed).repeats(cfg.same_place_m, cfg.repeat_window_s) == 0


@pytest.mark.parametrize("memory_s, most", [(0.0, None), (ControllerConfig().contact_memory_s, 1)])
def test_the_shipped_controller_too(memory_s, most):
    """The shipped model behind the shield, started facing the post."""
    contacts = at_post(run(SHIPPED, ControllerConfig(contact_memory_s=memory_s), 150))
    if most is None:
        assert len(contacts) >= 3, contacts
    else:
        assert len(contacts) <= most, contacts


def test_mmqn_eval_long_run_reports_each_map_and_the_worst(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "long.json"
    done = subprocess.run([sys.executable, "-m", "mmqn_cli.main", "eval", str(SHIPPED), "--long-run", "--steps", "60",
                           "--maps-per-family", "1", "--families", "rooms", "paper", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "worst map" in done.stdout and "per 1,000 steps" in done.stdout
    table = json.loads(out.read_text())
    assert [m["family"] for m in table["maps"]] == ["rooms", "paper"] and table["summary"]["steps"] == 120
    assert set(table["summary"]["worst"]) >= {"family", "map_seed", "contacts_per_1000", "repeats_within_window"}
    bad = subprocess.run([sys.executable, "-m", "mmqn_cli.main", "eval", str(SHIPPED), str(SHIPPED), "--long-run"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "exactly one ONNX model" in bad.stderr
