"""Depth camera, IR rangers and dock detector against hand-computed geometry."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.perception.fusion import PerceptionConfig, band_minimum
from hil_sim.world.config import CameraConfig, DepthNoise, IRConfig, WorldConfig
from hil_sim.world.physics import World
from hil_sim.world.sensors import apply_depth_model, linearise_depth
from tests.worlds import box_room, east_face, expected_band_min

NO_NOISE = WorldConfig(camera=CameraConfig(noise=DepthNoise(enabled=False)), ir=IRConfig(noise_enabled=False))


@pytest.fixture(scope="module")
def room_world():
    world = World(NO_NOISE, box_room(width_cells=32))
    yield world
    world.close()


@pytest.mark.parametrize("distance", [0.7, 1.0, 1.7, 2.5, 3.5, 4.6])
def test_band_minimum_matches_wall_geometry(room_world, distance):
    """The robot faces the east wall with the camera `distance` m from it."""
    grid, cam = room_world.grid, NO_NOISE.camera
    face = east_face(grid)
    x = face - distance - cam.mount_forward
    room_world.reset_robot((x, grid.height_m / 2, 0.0))
    depth = room_world.depth(np.random.default_rng(0))
    band = band_minimum(depth, PerceptionConfig())
    # The lowest band row samples the wall between its pixel centre and its lower edge.
    nearest, farthest = expected_band_min(face, x, cam, 1.0), expected_band_min(face, x, cam, 0.5)
    assert farthest - nearest < 0.003 * distance
    if farthest < cam.min_range:
        assert np.isnan(band[30:50]).all()
    else:
        # Z-buffer quantisation is well under a millimetre at these ranges.
        assert np.all(band[30:50] >= nearest - 1e-3) and np.all(band[30:50] <= farthest + 1e-3), (
            band[30:50], nearest, farthest)


def test_wall_too_close_or_too_far_gives_no_return(room_world):
    grid = room_world.grid
    face = east_face(grid)
    room_world.reset_robot((face - 0.35, grid.height_m / 2, 0.0))  # camera 0.25 m from the wall
    near = room_world.depth(np.random.default_rng(0))
    assert np.isnan(near[:, 30:50]).all(), "closer than 0.5 m must be no return, as a Kinect"
    wide = World(NO_NOISE, box_room(width_cells=32, height_cells=48))  # 8 m deep, 12 m wide
    try:
        wide.reset_robot((1.0, 6.0, 0.0))
        far = wide.depth(np.random.default_rng(0))  # east wall 6.75 m away
        assert np.isnan(far[:, 30:50]).all()
    finally:
        wide.close()


def test_depth_resolution_independent(room_world):
    grid = room_world.grid
    room_world.reset_robot((east_face(grid) - 2.0, grid.height_m / 2, 0.0))
    small = band_minimum(room_world.depth(np.random.default_rng(0)), PerceptionConfig())
    large = band_minimum(room_world.depth(np.random.default_rng(0), 640, 480), PerceptionConfig())
    # The 640 x 480 block minimum sees the bottom of each block, a little nearer.
    assert np.all(large[30:50] <= small[30:50] + 1e-3)
    np.testing.assert_allclose(large[30:50], small[30:50], atol=0.05)


def test_linearise_depth_inverts_projection():
    near, far = 0.05, 10.0
    z = np.array([0.1, 0.5, 1.0, 4.9])
    buffer = (1.0 / near - 1.0 / z) / (1.0 / near - 1.0 / far)
    np.testing.assert_allclose(linearise_depth(buffer, near, far), z, rtol=1e-9)
    assert np.isinf(linearise_depth(np.array([1.0]), near, far)).all()


def test_depth_noise_grows_with_square_of_distance():
    cfg = CameraConfig(noise=DepthNoise(enabled=True, sigma_quadratic=0.01, dropout=0.0))
    rng = np.random.default_rng(3)
    for z in (1.0, 2.0, 4.0):
        noisy = apply_depth_model(np.full((200, 200), z), cfg, rng)
        assert np.nanstd(noisy) == pytest.approx(0.01 * z * z, rel=0.05)


def test_depth_dropout_rate_and_noise_off():
    rng = np.random.default_rng(4)
    cfg = CameraConfig(noise=DepthNoise(enabled=True, sigma_quadratic=0.0, dropout=0.2))
    frame = apply_depth_model(np.full((100, 100), 2.0), cfg, rng)
    assert np.isnan(frame).mean() == pytest.approx(0.2, abs=0.02)
    off = apply_depth_model(np.full((10, 10), 2.0), CameraConfig(noise=DepthNoise(enabled=False)), rng)
    assert np.all(off == 2.0)


def test_ir_ranges_follow_geometry_and_rep117(room_world):
    grid, radius = room_world.grid, NO_NOISE.robot.radius
    face = east_face(grid)
    y = grid.height_m / 2
    rng = np.random.default_rng(0)
    room_world.reset_robot((face - radius - 0.8, y, 0.0))
    left, centre, right = room_world.ir(rng)
    assert centre == pytest.approx(0.8, abs=1e-3)
    side = (0.8 + radius) / math.cos(math.radians(30)) - radius
    assert left == pytest.approx(side, abs=1e-3) and right == pytest.approx(side, abs=1e-3)
    room_world.reset_robot((face - radius - 0.05, y, 0.0))
    assert room_world.ir(rng)[1] == -np.inf, "closer than min_range reads -Inf (REP 117)"
    room_world.reset_robot((face - radius - 1.7, y, 0.0))
    assert room_world.ir(rng)[1] == np.inf, "nothing in range reads +Inf (REP 117)"


def test_ir_left_is_left(room_world):
    """Facing north near the east wall: the wall is on the robot's right."""
    grid, radius = room_world.grid, NO_NOISE.robot.radius
    room_world.reset_robot((east_face(grid) - radius - 0.3, grid.height_m / 2, math.pi / 2))
    left, _, right = room_world.ir(np.random.default_rng(0))
    assert left == np.inf and np.isfinite(right)


def test_dock_seen_only_near_in_view_and_unoccluded(room_world):
    grid = room_world.grid
    dock = grid.dock
    rng = np.random.default_rng(0)
    room_world.reset_robot((dock.x + 1.5, dock.y, math.pi))  # facing the dock 1.5 m away
    seen = room_world.dock_pose(rng)
    assert seen is not None
    rel_x, rel_y, rel_yaw = seen
    assert rel_x == pytest.approx(1.5, abs=1e-6) and rel_y == pytest.approx(0.0, abs=1e-6)
    assert abs(abs(rel_yaw) - math.pi) < 1e-6  # the dock faces the robot
    room_world.reset_robot((dock.x + 1.5, dock.y, 0.0))  # facing away
    assert room_world.dock_pose(rng) is None
    room_world.reset_robot((dock.x + 3.0, dock.y, math.pi))  # beyond 2.5 m
    assert room_world.dock_pose(rng) is None


def test_dock_occluded_by_a_box():
    from hil_sim.world.grid import Box

    grid = box_room(extra=(Box(1.375, 2.0, 0.125, 0.25, 0.8),))
    world = World(NO_NOISE, grid)
    try:
        world.reset_robot((grid.dock.x + 2.0, grid.dock.y, math.pi))
        assert world.dock_pose(np.random.default_rng(0)) is None
    finally:
        world.close()


def test_camera_config_rejects_bad_values():
    from hil_sim.world.config import ConfigError

    for kwargs, needle in [({"hfov_deg": -5.0}, "hfov_deg"), ({"width": 0}, "width"),
                           ({"min_range": 6.0}, "max_range"), ({"pitch_deg": float("nan")}, "pitch_deg")]:
        with pytest.raises(ConfigError, match=needle):
            CameraConfig(**kwargs)
    with pytest.raises(ConfigError, match="max_range"):
        replace(IRConfig(), max_range=0.05)
