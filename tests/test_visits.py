"""The visits memory (controller/navigation/visits.py): fading, the egocentric crop, the ring's
aliasing, checkpoint state and bad input."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from controller.navigation.odometry import Pose
from controller.navigation.visits import REBASE, VisitConfig, VisitMemory
from controller.policy.place_input import PlaceInput

CENTRE = 40          # row 4, column 4 of the 9x9 crop


def at(row: int, col: int) -> int:
    return row * 9 + col


def memory(**kwargs: object) -> VisitMemory:
    return VisitMemory(VisitConfig(**kwargs))  # type: ignore[arg-type]


def reference_crop(visits: list[tuple[float, float, float, float]], pose: Pose, now: float, driven: float,
                   cfg: VisitConfig) -> np.ndarray:
    """The definition, slowly: per-cell weights in a dict, each sample's cell by floor."""
    cells: dict[tuple[int, int], tuple[float, float, float]] = {}
    for x, y, t, d in visits:
        key = (math.floor(x / cfg.cell_m), math.floor(y / cfg.cell_m))
        w, t0, d0 = cells.get(key, (0.0, t, d))
        w *= math.exp(-math.log(2) * (t - t0) / cfg.half_life_s) * math.exp(-(d - d0) / cfg.drift_m)
        cells[key] = (w + 1.0, t, d)
    c = (cfg.cells - 1) / 2
    out = np.zeros(cfg.cells * cfg.cells)
    for r in range(cfg.cells):
        for k in range(cfg.cells):
            fwd, left = (c - r) * cfg.cell_m, (c - k) * cfg.cell_m
            wx = pose.x + math.cos(pose.yaw) * fwd - math.sin(pose.yaw) * left
            wy = pose.y + math.sin(pose.yaw) * fwd + math.cos(pose.yaw) * left
            w, t0, d0 = cells.get((math.floor(wx / cfg.cell_m), math.floor(wy / cfg.cell_m)), (0.0, now, driven))
            w *= math.exp(-math.log(2) * (now - t0) / cfg.half_life_s) * math.exp(-(driven - d0) / cfg.drift_m)
            out[r * cfg.cells + k] = w / (1 + w)
    return out


# --- config ---------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value, expected", [
    ("cells", 8, "an odd integer"), ("cells", 0, "an odd integer"), ("cells", 33, "an odd integer"),
    ("cells", True, "an odd integer"), ("cell_m", 0.0, "a finite number > 0"),
    ("cell_m", math.nan, "a finite number > 0"), ("half_life_s", -1.0, "a finite number > 0"),
    ("drift_m", math.inf, "a finite number > 0"), ("ring_factor", 1, "an integer >= 2"),
])
def test_config_refuses_bad_values_naming_the_field(field, value, expected):
    with pytest.raises(ValueError, match=rf"^VisitConfig\.{field} = {re.escape(repr(value))}: expected {expected}"):
        VisitConfig(**{field: value})


def test_config_matches_the_model_contracts_place_input():
    assert VisitConfig().place_input() == PlaceInput()
    assert VisitConfig.from_place_input(PlaceInput(cells=7, half_life_s=60.0)) == VisitConfig(cells=7, half_life_s=60.0)
    assert VisitConfig().ring == 64 and VisitConfig(cells=3).ring == 16


# --- fading ---------------------------------------------------------------------------------

def test_an_empty_memory_crops_zeros():
    crop = memory().crop(Pose(0.1, 0.2, 0.3), 0.0, 0.0)
    assert crop.shape == (81,) and crop.dtype == np.float32 and not crop.any()


def test_visits_add_up_and_squash_to_below_one():
    m, pose = memory(), Pose(0.25, 0.25, 0.0)
    m.visit(pose, 0.0, 0.0)
    assert m.crop(pose, 0.0, 0.0)[CENTRE] == pytest.approx(0.5)
    m.visit(pose, 0.0, 0.0)
    crop = m.crop(pose, 0.0, 0.0)
    assert crop[CENTRE] == pytest.approx(2 / 3) and np.count_nonzero(crop) == 1
    for _ in range(10_000):
        m.visit(pose, 0.0, 0.0)
    assert 0.999 < m.crop(pose, 0.0, 0.0)[CENTRE] < 1.0


@pytest.mark.parametrize("now, driven, weight", [(120.0, 0.0, 0.5), (240.0, 0.0, 0.25), (0.0, 50.0, math.exp(-1)),
                                                 (120.0, 50.0, 0.5 * math.exp(-1))])
def test_weights_fade_with_time_and_with_distance_driven(now, driven, weight):
    m, pose = memory(), Pose(0.25, 0.25, 0.0)
    m.visit(pose, 0.0, 0.0)
    assert m.crop(pose, now, driven)[CENTRE] == pytest.approx(weight / (1 + weight), rel=1e-6)


def test_a_visit_fades_the_stored_weight_before_adding_one():
    m, pose = memory(), Pose(0.25, 0.25, 0.0)
    m.visit(pose, 0.0, 0.0)
    m.visit(pose, 120.0, 0.0)
    assert m.crop(pose, 120.0, 0.0)[CENTRE] == pytest.approx(1.5 / 2.5, rel=1e-6)


def test_a_clock_that_steps_back_fades_nothing_and_grows_nothing():
    m, pose = memory(), Pose(0.25, 0.25, 0.0)
    m.visit(pose, 100.0, 10.0)
    assert m.crop(pose, 0.0, 0.0)[CENTRE] == pytest.approx(0.5)


def test_fading_survives_the_reference_moving_up():
    m, here, there = memory(), Pose(0.25, 0.25, 0.0), Pose(3.25, 0.25, 0.0)
    m.visit(here, 0.0, 0.0)
    late = (REBASE + 10) * 120.0 / math.log(2)    # long enough for a rebase
    m.visit(there, late, 0.0)
    crop_here = m.crop(here, late, 0.0)
    assert crop_here[CENTRE] == 0.0 or crop_here[CENTRE] < 1e-100
    assert m.crop(there, late, 0.0)[CENTRE] == pytest.approx(0.5)
    m.visit(there, late + 120.0, 0.0)
    assert m.crop(there, late + 120.0, 0.0)[CENTRE] == pytest.approx(1.5 / 2.5, rel=1e-6)


# --- the crop's frame -----------------------------------------------------------------------

@pytest.mark.parametrize("yaw, visited, index", [
    (0.0, (1.25, 0.25), at(2, 4)),             # 1 m ahead: two rows up
    (0.0, (0.25, 1.25), at(4, 2)),             # 1 m to the left: two columns left
    (0.0, (-0.75, -0.25), at(6, 5)),           # behind and to the right
    (math.pi / 2, (0.25, 1.25), at(2, 4)),     # facing +y, +y is ahead
    (math.pi / 2, (-0.75, 0.25), at(4, 2)),    # facing +y, -x is to the left
    (math.pi, (1.25, 0.25), at(6, 4)),         # facing -x, +x is behind
])
def test_the_crop_is_in_the_robots_frame(yaw, visited, index):
    m = memory()
    m.visit(Pose(*visited, 0.0), 0.0, 0.0)
    crop = m.crop(Pose(0.25, 0.25, yaw), 0.0, 0.0)
    assert crop[index] == pytest.approx(0.5) and np.count_nonzero(crop) == 1, crop.reshape(9, 9)


def test_the_crop_matches_the_definition_along_a_random_drive():
    cfg = VisitConfig()
    m, rng, visits = VisitMemory(cfg), np.random.default_rng(3), []
    x, y, yaw, driven = -2.0, 3.0, 0.0, 0.0
    for k in range(600):
        yaw += rng.normal(0.0, 0.3)
        step = rng.uniform(0.0, 0.06)
        x, y = float(np.clip(x + step * math.cos(yaw), -7, 7)), float(np.clip(y + step * math.sin(yaw), -7, 7))
        driven += step
        pose, now = Pose(x, y, yaw), 0.2 * k
        m.visit(pose, now, driven)
        visits.append((x, y, now, driven))
        if k % 50 == 49:
            np.testing.assert_allclose(m.crop(pose, now, driven), reference_crop(visits, pose, now, driven, cfg),
                                       rtol=1e-5, atol=1e-6)


def ring_crop(slots: dict[tuple[int, int], tuple[tuple[int, int], float, float, float]], pose: Pose, now: float,
              driven: float, cfg: VisitConfig) -> np.ndarray:
    """The ring's definition, slowly: each slot holds its last cell's weight; another cell reads 0."""
    c, n, out = (cfg.cells - 1) / 2, cfg.ring, np.zeros(cfg.cells * cfg.cells)
    for r in range(cfg.cells):
        for k in range(cfg.cells):
            fwd, left = (c - r) * cfg.cell_m, (c - k) * cfg.cell_m
            cell = (math.floor((pose.x + math.cos(pose.yaw) * fwd - math.sin(pose.yaw) * left) / cfg.cell_m),
                    math.floor((pose.y + math.sin(pose.yaw) * fwd + math.cos(pose.yaw) * left) / cfg.cell_m))
            held, w, t0, d0 = slots.get((cell[0] % n, cell[1] % n), (cell, 0.0, now, driven))
            w = 0.0 if held != cell else w * math.exp(-math.log(2) * (now - t0) / cfg.half_life_s -
                                                       (driven - d0) / cfg.drift_m)
            out[r * cfg.cells + k] = w / (1 + w)
    return out


@pytest.mark.parametrize("cells, ring_factor", [(9, 4), (9, 2), (3, 2), (15, 2)])
def test_the_crop_matches_the_rings_definition_across_many_rings(cells, ring_factor):
    """Long legs across the ring (aliased slots, the crop's window moved and rebuilt many times),
    a resume part-way: every crop reads what the ring holds."""
    cfg = VisitConfig(cells=cells, ring_factor=ring_factor)
    m, rng, n = VisitMemory(cfg), np.random.default_rng(cells), cfg.ring
    slots: dict[tuple[int, int], tuple[tuple[int, int], float, float, float]] = {}
    x, y, yaw, driven = 0.1, -0.2, 0.0, 0.0
    for k in range(2500):
        yaw += rng.normal(0.0, 0.05) if k % 400 else rng.uniform(-3, 3)
        step = rng.uniform(0.0, 0.3)
        x, y, driven = x + step * math.cos(yaw), y + step * math.sin(yaw), driven + step
        pose, now = Pose(x, y, yaw), 0.1 * k
        m.visit(pose, now, driven)
        cell = (math.floor(x / cfg.cell_m), math.floor(y / cfg.cell_m))
        held, w, t0, d0 = slots.get((cell[0] % n, cell[1] % n), (cell, 0.0, now, driven))
        w = 0.0 if held != cell else w * math.exp(-math.log(2) * (now - t0) / cfg.half_life_s -
                                                   (driven - d0) / cfg.drift_m)
        slots[(cell[0] % n, cell[1] % n)] = (cell, w + 1.0, now, driven)
        if k == 1200:
            resumed = VisitMemory(cfg)
            resumed.set_state(m.get_state())
            m = resumed
        if k % 7 == 0:
            np.testing.assert_allclose(m.crop(pose, now, driven), ring_crop(slots, pose, now, driven, cfg),
                                       rtol=1e-5, atol=1e-6, err_msg=f"step {k}")


def test_an_aliased_slot_reads_as_unvisited_and_is_overwritten():
    m = memory()
    span = m.config.ring * m.config.cell_m            # 32 m: the same slot
    here, alias = Pose(0.25, -0.25, 0.0), Pose(0.25 + span, -0.25 + span, 0.0)
    m.visit(here, 0.0, 0.0)
    assert m.crop(alias, 0.0, 0.0)[CENTRE] == 0.0
    m.visit(alias, 0.0, 0.0)
    assert m.crop(alias, 0.0, 0.0)[CENTRE] == pytest.approx(0.5)
    assert m.crop(here, 0.0, 0.0)[CENTRE] == 0.0


def test_reset_forgets():
    m, pose = memory(), Pose(0.25, 0.25, 0.0)
    m.visit(pose, 0.0, 0.0)
    m.reset()
    assert not m.crop(pose, 0.0, 0.0).any()


@pytest.mark.parametrize("pose, now, driven", [
    (Pose(math.nan, 0.0, 0.0), 0.0, 0.0), (Pose(2e6, 0.0, 0.0), 0.0, 0.0), (Pose(0.0, 0.0, math.inf), 0.0, 0.0),
    (Pose(0.0, 0.0, 0.0), math.nan, 0.0), (Pose(0.0, 0.0, 0.0), 0.0, math.inf)])
def test_bad_input_is_refused(pose, now, driven):
    m = memory()
    for call in (m.visit, m.crop):
        with pytest.raises(ValueError, match="expected finite"):
            call(pose, now, driven)


# --- checkpoint state -----------------------------------------------------------------------

def driven_memory(seed: int = 0) -> VisitMemory:
    m, rng = memory(), np.random.default_rng(seed)
    for k in range(300):
        m.visit(Pose(*rng.uniform(-4, 4, 2), 0.0), 1.7e9 + 0.2 * k, 0.05 * k)
    return m


def test_state_resumes_exactly():
    a = driven_memory()
    b = memory()
    b.set_state(a.get_state())
    rng = np.random.default_rng(9)
    for k in range(300, 400):
        pose = Pose(*rng.uniform(-4, 4, 2), rng.uniform(-3, 3))
        now = 1.7e9 + 0.2 * k
        for m in (a, b):
            m.visit(pose, now, 0.05 * k)
        assert np.array_equal(a.crop(pose, now, 0.05 * k), b.crop(pose, now, 0.05 * k))
    assert all(np.array_equal(a.get_state()[k], b.get_state()[k]) for k in a.get_state())


def test_get_state_returns_copies():
    m = driven_memory()
    state = m.get_state()
    state["value"][:] = 7.0
    assert not np.array_equal(m.get_state()["value"], state["value"])


def damaged(change: str) -> dict[str, np.ndarray]:
    state = driven_memory().get_state()
    used = int(np.flatnonzero(state["key"] != np.iinfo(np.int64).min)[0])
    if change == "missing":
        del state["clock"]
    elif change == "shape":
        state["value"] = state["value"][:-1]
    elif change == "config":
        state["config"] = VisitMemory(VisitConfig(half_life_s=60.0)).get_state()["config"]
    elif change == "misplaced":
        state["key"][used] += 1
    elif change == "nan":
        state["value"][used] = math.nan
    elif change == "unused value":
        state["value"][state["key"] == np.iinfo(np.int64).min] = 1.0
    elif change == "clock":
        state["clock"] = np.array([5.0, 1.0])
    elif change == "int value":
        state["value"] = state["value"].astype(np.int64)
    return state


@pytest.mark.parametrize("change, message", [
    ("missing", "missing ['clock']"), ("shape", "value: expected finite floats"), ("config", "config: expected"),
    ("misplaced", "maps to it"), ("nan", "value: expected finite"), ("unused value", "unused slot"),
    ("clock", "clock: expected"), ("int value", "value: expected finite floats"),
])
def test_set_state_refuses_bad_state_and_changes_nothing(change, message):
    m = driven_memory(seed=1)
    before = m.get_state()
    with pytest.raises(ValueError, match=re.escape(message)):
        m.set_state(damaged(change))
    assert all(np.array_equal(before[k], m.get_state()[k]) for k in before)


def test_step_is_visit_then_crop():
    a, b, rng = memory(), memory(), np.random.default_rng(4)
    for k in range(200):
        pose, now, driven = Pose(*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)), 0.1 * k, 0.05 * k
        weight, crop = a.step(pose, now, driven)
        assert weight == b.visit(pose, now, driven)
        assert np.array_equal(crop, b.crop(pose, now, driven))
    with pytest.raises(ValueError, match="expected finite"):
        a.step(Pose(math.nan, 0.0, 0.0), 30.0, 10.0)
