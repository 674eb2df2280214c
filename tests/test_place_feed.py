"""The place input in Controller.step (controller/core/place_feed.py): the network is fed the visit
memory's crop after the scaled stack, zeros without odometry, a fresh memory after a break of the
odom frame, and the memory survives checkpoints; a frames-only model is fed as before."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.navigation.odometry import Pose
from controller.navigation.visits import VisitConfig, VisitMemory
from controller.perception.readings import BatteryReading, DepthReading, OdomReading, RangeReading, Readings
from controller.policy.place_input import PlaceInput
from tests.controller_fixtures import load_policy, write_model

PERIOD = 0.2
PLACE = PlaceInput("visits-v1", cells=9, cell_m=0.5, half_life_s=120.0, drift_m=50.0)
CONFIG = ControllerConfig(place_input=PLACE)
OPEN = np.full((60, 80), 3.0, dtype=np.float32)
CLEAR_IR = np.array([np.inf, np.inf, np.inf], dtype=np.float32)


@pytest.fixture(scope="module")
def place_model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("place") / "place.onnx", CONFIG)


def path_pose(k: int) -> Pose:
    """A drive of 5 cm a step on a slow curve: crosses several 0.5 m cells, no jump, no freeze."""
    return Pose(0.05 * k * math.cos(0.02 * k), 0.05 * k * math.sin(0.02 * k), 0.03 * k)


def readings(t: float, pose: Pose | None) -> Readings:
    odom = None if pose is None else OdomReading(pose.x, pose.y, pose.yaw, 0.25, 0.0, t)
    return Readings(DepthReading(OPEN, t), RangeReading(CLEAR_IR, t), BatteryReading(0.9, False, -1.0, t),
                    odom=odom)


def controller(model, config=CONFIG, seed=0) -> Controller:
    return Controller(config, load_policy(model, config), np.random.default_rng(seed), now=0.0)


def spy(c: Controller, monkeypatch) -> list:
    """Every call of the policy's control-step path, its arguments copied."""
    calls, real = [], c.policy.scaled_q_values

    def recorded(stack, scale, *place):
        calls.append((stack.copy(), scale, *(p.copy() for p in place)))
        return real(stack, scale, *place)
    monkeypatch.setattr(c.policy, "scaled_q_values", recorded)
    return calls


class Reference:
    """A VisitMemory fed the same poses, times and odometer, as training's pipeline feeds its own."""

    def __init__(self) -> None:
        self.memory, self.driven, self.last = VisitMemory(VisitConfig.from_place_input(PLACE)), 0.0, None

    def step(self, pose: Pose, t: float) -> tuple[float, np.ndarray]:
        if self.last is not None:
            self.driven += math.hypot(pose.x - self.last.x, pose.y - self.last.y)
        self.last = pose
        weight = self.memory.visit(pose, t, self.driven)
        return weight, self.memory.crop(pose, t, self.driven)


def test_the_network_is_fed_the_visit_crop_after_the_scaled_stack(place_model, monkeypatch):
    c = controller(place_model)
    calls, ref = spy(c, monkeypatch), Reference()
    for k in range(40):
        t = k * PERIOD
        command = c.step(readings(t, path_pose(k)), t)
        weight, crop = ref.step(path_pose(k), t)
        stack, scale, place = calls[-1]
        assert np.array_equal(place, crop), f"step {k}: the crop fed is not the visit memory's"
        assert np.array_equal(stack, c.stack.state) and scale == np.float32(c.policy.metadata.observation_scale)
        fed = np.concatenate([stack * scale, place])
        np.testing.assert_allclose(command.q_values, c.policy.q_values(fed), rtol=1e-5, atol=1e-6)
        assert c.sample.visit_weight == weight and np.array_equal(c.sample.place, crop)
    assert c.diagnostics(t)["place_input"]["state"] == "fed"
    assert np.count_nonzero(crop) > 3 and 0.0 < crop.max() < 1.0, "a crop of a drive shows the cells it crossed"
    assert c.place_feed.driven_m == pytest.approx(ref.driven, abs=1e-12)


def test_without_odometry_the_place_input_is_zeros_and_says_so(place_model, monkeypatch):
    c = controller(place_model)
    calls = spy(c, monkeypatch)
    for k in range(3):
        command = c.step(readings(k * PERIOD, None), k * PERIOD)
        assert not np.any(calls[-1][2]) and calls[-1][2].shape == (PLACE.width,)
        assert c.sample.visit_weight is None and command.reason == "policy"   # it drives on
    diag = c.diagnostics(0.4)["place_input"]
    assert diag["state"].startswith("no odometry") and diag["state"].endswith("zeros") and diag["warn"]
    assert c.place_feed.spells == 1
    for k in range(3, 8):
        c.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
    assert np.any(calls[-1][2]) and c.diagnostics(1.4)["place_input"]["warn"] == ""
    # odometry goes silent: stale after sensor_timeout_s (0.5 s), zeros again, a second spell
    last = path_pose(7)
    for k in range(8, 13):
        t = k * PERIOD
        c.step(Readings(DepthReading(OPEN, t), RangeReading(CLEAR_IR, t), BatteryReading(0.9, False, -1.0, t),
                        odom=OdomReading(last.x, last.y, last.yaw, 0.25, 0.0, 7 * PERIOD)), t)
    assert not np.any(calls[-1][2]) and c.place_feed.spells == 2
    assert "no odometry (stale)" in c.diagnostics(2.4)["place_input"]["state"]


def test_an_odometry_break_resets_the_visit_memory(place_model, monkeypatch):
    c = controller(place_model)
    calls = spy(c, monkeypatch)
    for k in range(30):
        c.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
    before = c.place_feed.driven_m
    assert np.count_nonzero(calls[-1][2]) > 3
    t = 30 * PERIOD      # the base driver restarts: odometry back at the origin, a "reset" break
    c.step(readings(t, Pose(0.0, 0.0, 0.0)), t)
    assert c.place.odom.breaks == 1 and c.place_feed.resets == 1
    assert "odometry break" in c.diagnostics(t)["place_input"]["last_reset"]
    fresh = VisitMemory(VisitConfig.from_place_input(PLACE))
    assert c.sample.visit_weight == fresh.visit(Pose(0.0, 0.0, 0.0), t, before) == 0.0
    assert np.array_equal(calls[-1][2], fresh.crop(Pose(0.0, 0.0, 0.0), t, before)), "cells of the old frame remain"
    assert c.place_feed.driven_m == before, "the odometer counted the jump back to the origin"


def _through_a_file(state):
    """As a checkpoint stores it: arrays through an .npz (no pickle), the rest through JSON."""
    arrays, meta = state
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as loaded:
        arrays = {k: loaded[k] for k in loaded.files}
    return arrays, json.loads(json.dumps(meta))


def test_a_checkpoint_resumes_the_visit_memory_exactly(place_model, monkeypatch):
    a = controller(place_model)
    for k in range(25):
        a.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
    arrays, meta = _through_a_file(a.get_state())
    assert any(key.startswith("place_input.visits.") for key in arrays)
    b = controller(place_model, seed=1)
    b.set_state(arrays, meta, exact=True)
    calls_a, calls_b = spy(a, monkeypatch), spy(b, monkeypatch)
    for k in range(25, 45):
        t = k * PERIOD
        qa, qb = a.step(readings(t, path_pose(k)), t).q_values, b.step(readings(t, path_pose(k)), t).q_values
        assert np.array_equal(calls_a[-1][2], calls_b[-1][2]) and np.array_equal(qa, qb)
        assert a.sample.visit_weight == b.sample.visit_weight
    assert a.diagnostics(t)["place_input"] == b.diagnostics(t)["place_input"]


def test_a_real_restart_keeps_the_visits_while_odometry_continues(place_model, monkeypatch):
    a = controller(place_model)
    for k in range(25):
        a.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
    saved = _through_a_file(a.get_state())
    calls_a = spy(a, monkeypatch)
    t = 100.0            # the power came back later; the base driver kept its odometry
    a.step(readings(t, path_pose(24)), t)
    kept = controller(place_model, seed=1)
    kept.set_state(*saved, exact=False)
    calls = spy(kept, monkeypatch)
    kept.step(readings(t, path_pose(24)), t)
    assert kept.place_feed.resets == 0 and np.array_equal(calls[-1][2], calls_a[-1][2])
    for start, now, why in ((Pose(0.0, 0.0, 0.0), t, "restarted too"), (path_pose(24), 1.0, "clock")):
        other = controller(place_model, seed=1)   # odometry restarted at the origin; a clock behind the save
        other.set_state(*saved, exact=False)
        calls = spy(other, monkeypatch)
        other.step(readings(now, start), now)
        assert other.place_feed.resets == 1 and why in other.place_feed.why
        fresh = VisitMemory(VisitConfig.from_place_input(PLACE))
        fresh.visit(start, now, 0.0)
        assert np.array_equal(calls[-1][2], fresh.crop(start, now, 0.0)), "only this step's own visit should remain"


def test_a_checkpoint_without_a_place_input_still_loads(place_model, forward_model):
    frames_only = controller(forward_model, ControllerConfig())
    for k in range(5):
        frames_only.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
    arrays, meta = frames_only.get_state()
    assert not any(key.startswith("place_input.") for key in arrays) and "place_input" not in meta
    again = controller(forward_model, ControllerConfig())
    again.set_state(arrays, meta, exact=True)
    assert again.steps == frames_only.steps and again.place_feed is None
    # a place model's controller given a checkpoint from before the place input: the rest is restored
    c = controller(place_model)
    fresh = c.place_feed
    c.set_state(arrays, meta, exact=False)
    assert c.place_feed is fresh and c.steps == frames_only.steps


def test_a_frames_only_model_is_fed_as_before(forward_model, monkeypatch):
    c = controller(forward_model, ControllerConfig())
    calls = spy(c, monkeypatch)
    for k in range(5):
        command = c.step(readings(k * PERIOD, path_pose(k)), k * PERIOD)
        assert len(calls[-1]) == 2, "a frames-only model got a place argument"
        stack, scale = calls[-1]
        assert np.array_equal(command.q_values, c.policy.q_values(stack * scale))
    assert c.place_feed is None and c.sample.place is None and c.sample.visit_weight is None
    assert "place_input" not in c.diagnostics(1.0)
