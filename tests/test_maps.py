"""Tests for hil_sim.world.maps: seeded layouts, geometry helpers and PNG rendering."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from hil_sim.world.grid import (
    Box,
    DockSite,
    GridMap,
    MapConfig,
    MapError,
    MapFamily,
    centre_clearance,
    footprint_cells,
    is_pose_free,
    sample_free_pose,
)
from hil_sim.world.map_render import render_map_png
from hil_sim.world.maps import HELDOUT_SEEDS, SEED_MAX, TRAIN_SEEDS, generate_map, split_of

SEEDS = (0, 1, 10_050)
CONFIG = MapConfig(movable_obstacles=3)
PASSAGE_FAMILIES = {MapFamily.ROOMS, MapFamily.CORRIDORS, MapFamily.DEAD_ENDS, MapFamily.PAPER}


@pytest.fixture(scope="module")
def maps() -> dict[tuple[MapFamily, int], GridMap]:
    return {(f, s): generate_map(f, s, CONFIG) for f in MapFamily for s in SEEDS}


KEYS = [(f, s) for f in MapFamily for s in SEEDS]
IDS = [f"{f.value}-{s}" for f, s in KEYS]


def box_cells(grid: GridMap, b: Box) -> tuple[slice, slice]:
    res = grid.resolution
    return (slice(round((b.y - b.half_y) / res), round((b.y + b.half_y) / res)),
            slice(round((b.x - b.half_x) / res), round((b.x + b.half_x) / res)))


def rect_cells(grid: GridMap, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
    """Cells sharing interior with the rectangle."""
    res = grid.resolution
    return (slice(math.floor(y0 / res + 1e-9), math.ceil(y1 / res - 1e-9)),
            slice(math.floor(x0 / res + 1e-9), math.ceil(x1 / res - 1e-9)))


def dock_area(d: DockSite, depth: float = 1.5, width: float = 0.75) -> tuple[float, float, float, float]:
    c, s = round(math.cos(d.yaw)), round(math.sin(d.yaw))
    xs = (d.x - 0.1 * c - abs(s) * width / 2, d.x + depth * c + abs(s) * width / 2)
    ys = (d.y - 0.1 * s - abs(c) * width / 2, d.y + depth * s + abs(c) * width / 2)
    return min(xs), min(ys), max(xs), max(ys)


def free_runs(occ: np.ndarray) -> list[int]:
    """Lengths of maximal free runs along rows and columns."""
    out = []
    for m in (occ, occ.T):
        for line in m:
            edges = np.flatnonzero(np.diff(np.r_[1, line.astype(int), 1]))
            out += list(edges[1::2] - edges[::2])
    return out


# ---------------------------------------------------------------- every family


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_border_is_wall_and_shapes(maps, key):
    g = maps[key]
    occ = g.occupancy
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    assert (g.rows, g.cols) == occ.shape == g.reachable.shape
    assert math.isclose(g.width_m, g.cols * g.resolution) and math.isclose(g.height_m, g.rows * g.resolution)
    assert not occ.flags.writeable and not g.reachable.flags.writeable
    assert g.family is key[0] and g.seed == key[1]


@pytest.mark.parametrize("family", list(MapFamily))
def test_deterministic_and_seed_dependent(maps, family):
    a, b = generate_map(family.value, 1, CONFIG), maps[(family, 1)]
    assert np.array_equal(a.occupancy, b.occupancy) and np.array_equal(a.reachable, b.reachable)
    assert (a.walls, a.movable, a.dock, a.start) == (b.walls, b.movable, b.dock, b.start)
    other = maps[(family, 0)]
    if family is MapFamily.PAPER:   # fixed layout; the seed jitters the boxes
        assert a.walls != other.walls
    else:
        assert not np.array_equal(a.occupancy, other.occupancy)


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_walls_rasterise_to_occupancy(maps, key):
    g = maps[key]
    count = np.zeros(g.occupancy.shape, dtype=int)
    for b in g.walls:
        count[box_cells(g, b)] += 1
        lo, hi = CONFIG.obstacle_height_range
        assert b.height == CONFIG.wall_height or lo <= b.height <= hi
    assert count.max() == 1 and np.array_equal(count == 1, g.occupancy)
    assert len(g.walls) < g.occupancy.sum() / 4   # merged, not one box per cell


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_start_dock_and_movable(maps, key):
    g = maps[key]
    r = CONFIG.robot_radius
    x, y, yaw = g.start
    assert is_pose_free(g, x, y, r + 0.1) and -math.pi <= yaw <= math.pi
    d = g.dock
    assert d.yaw in (0.0, math.pi / 2, math.pi, -math.pi / 2)
    nx, ny = round(math.cos(d.yaw)), round(math.sin(d.yaw))
    face = (d.x - 0.1 * nx, d.y - 0.1 * ny)
    assert g.occupancy[g.world_to_cell(face[0] - 0.01 * nx, face[1] - 0.01 * ny)]   # wall right behind
    area = rect_cells(g, *dock_area(d))
    assert not g.occupancy[area].any() and g.reachable[area].all()
    assert is_pose_free(g, d.x + r * nx, d.y + r * ny, r)   # the docked pose itself is collision-free
    assert math.hypot(x - d.x, y - d.y) >= 2.0
    assert len(g.movable) == CONFIG.movable_obstacles
    for b in g.movable:
        cells = rect_cells(g, b.x - b.half_x, b.y - b.half_y, b.x + b.half_x, b.y + b.half_y)
        assert g.reachable[cells].all() and not g.occupancy[cells].any()
        gap = math.hypot(max(abs(x - b.x) - b.half_x, 0), max(abs(y - b.y) - b.half_y, 0))
        assert gap >= r + 0.1
        ax0, ay0, ax1, ay1 = dock_area(d)
        assert b.x + b.half_x <= ax0 or b.x - b.half_x >= ax1 or b.y + b.half_y <= ay0 or b.y - b.half_y >= ay1


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_reachable_share(maps, key):
    g = maps[key]
    free = ~g.occupancy
    assert not (g.reachable & g.occupancy).any()
    share = g.reachable.sum() / free.sum()
    assert share > (0.9 if key[0] in PASSAGE_FAMILIES else 0.4)


@pytest.mark.parametrize("key", KEYS, ids=IDS)
def test_passages_at_least_three_cells(maps, key):
    # every doorway, corridor and gap between boxes is >= 3 cells (0.75 m) across
    assert min(free_runs(maps[key].occupancy)) >= 3


@pytest.mark.parametrize("seed", SEEDS)
def test_rooms_has_several_rooms(maps, seed):
    occ = maps[(MapFamily.ROOMS, seed)].occupancy
    # close the doorways (free runs of <= 4 cells between walls; rooms are >= 8 cells across) and count rooms
    closed = occ.copy()
    for m, c in ((occ, closed), (occ.T, closed.T)):
        for i, line in enumerate(m):
            edges = np.flatnonzero(np.diff(np.r_[1, line.astype(int), 1]))
            for a, b in zip(edges[::2], edges[1::2], strict=False):
                if b - a <= 4:
                    c[i, a:b] = True
    _, n_rooms = ndimage.label(~closed)
    assert n_rooms > 1


@pytest.mark.parametrize("seed", SEEDS)
def test_dead_ends_has_dead_ends(maps, seed):
    from hil_sim.world.layouts import CORRIDOR_M

    occ = maps[(MapFamily.DEAD_ENDS, seed)].occupancy
    k = round(CORRIDOR_M / 0.25)  # corridor width in cells
    caps = 0
    for i in range(1, occ.shape[0] - k):
        for j in range(1, occ.shape[1] - k):
            if occ[i:i + k, j:j + k].any():
                continue
            sides = (occ[i - 1, j:j + k].all(), occ[i + k, j:j + k].all(),
                     occ[i:i + k, j - 1].all(), occ[i:i + k, j + k].all())
            caps += sum(sides) == 3
    assert caps >= 4


@pytest.mark.parametrize("seed", SEEDS)
def test_cluttered_has_many_boxes(seed):
    g = generate_map("cluttered", seed, MapConfig(wall_height=1.0))
    boxes = [b for b in g.walls if b.height < 1.0]
    assert len(boxes) >= 8


def test_paper_is_about_8_by_6():
    g = generate_map(MapFamily.PAPER, 3, MapConfig(width_m=20.0, height_m=20.0))
    assert (g.width_m, g.height_m) == (8.0, 6.0)


@pytest.mark.parametrize("family", list(MapFamily))
@pytest.mark.parametrize("size", [(3.0, 3.0), (25.0, 4.0)])
def test_extreme_sizes_generate(family, size):
    g = generate_map(family, 7, MapConfig(width_m=size[0], height_m=size[1]))
    assert g.reachable.sum() > 0.4 * (~g.occupancy).sum()


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("family, seed, bad", [
    ("kitchen", 0, "kitchen"), ("rooms", -1, "-1"), ("rooms", 2**31, str(2**31)),
    ("rooms", True, "True"), ("rooms", 1.5, "1.5"), ("rooms", "3", "'3'"),
])
def test_bad_family_or_seed(family, seed, bad):
    with pytest.raises(MapError) as e:
        generate_map(family, seed)
    assert bad in str(e.value)
    if family == "kitchen":
        assert all(f.value in str(e.value) for f in MapFamily)
    else:
        assert str(SEED_MAX) in str(e.value)


@pytest.mark.parametrize("kwargs, bad", [
    (dict(width_m=-3.0), "-3.0"), (dict(width_m=5.1), "5.1"), (dict(height_m=2.5), "2.5"),
    (dict(width_m=60.0), "60.0"), (dict(resolution=0.0), "0.0"), (dict(movable_obstacles=-2), "-2"),
    (dict(obstacle_height_range=(0.2, 0.8)), "0.2"), (dict(wall_height=float("nan")), "nan"),
    (dict(robot_radius=True), "True"),
])
def test_bad_config(kwargs, bad):
    with pytest.raises(MapError) as e:
        MapConfig(**kwargs)
    name = next(iter(kwargs))
    assert bad in str(e.value) and f"MapConfig.{name}" in str(e.value)
    assert isinstance(e.value, ValueError)


def test_split_of():
    assert [split_of(s) for s in (0, 9_999, 10_000, 10_099, 10_100)] == [
        "train", "train", "heldout", "heldout", "other"]
    assert range(0, 10_000) == TRAIN_SEEDS and range(10_000, 10_100) == HELDOUT_SEEDS


# ---------------------------------------------------------------- geometry on a hand-made map


def small_map() -> GridMap:
    occ = np.zeros((6, 8), dtype=bool)
    occ[0], occ[-1], occ[:, 0], occ[:, -1] = True, True, True, True
    occ[2, 4] = True    # a pillar at x in [1.0, 1.25), y in [0.5, 0.75)
    return GridMap(MapFamily.ROOMS, 0, 0.25, occ, (), (), DockSite(0.35, 0.6, 0.0), (0.6, 0.6, 0.0),
                   ~occ, 2.0, 1.5)


def test_is_pose_free_small():
    g = small_map()
    assert is_pose_free(g, 0.5, 1.0, 0.2)
    assert not is_pose_free(g, 0.5, 1.0, 0.3)          # reaches the left wall (x = 0.25)
    assert is_pose_free(g, 0.75, 0.625, 0.25)           # tangent to the pillar's face at x = 1.0: free
    assert not is_pose_free(g, 0.76, 0.625, 0.25)
    # diagonal to the pillar's corner (1.0, 0.75): an exact disc test, not the disc's bounding square
    assert is_pose_free(g, 0.85, 0.90, 0.2)             # 0.212 m from the corner
    assert not is_pose_free(g, 0.88, 0.87, 0.2)         # 0.170 m from the corner
    assert not is_pose_free(g, 1.1, 0.6, 0.01)          # inside the pillar
    assert not is_pose_free(g, -1.0, 0.6, 0.1)          # outside the map
    with pytest.raises(MapError):
        is_pose_free(g, 0.5, 0.5, -0.1)


def test_footprint_cells_small():
    g = small_map()
    rows, cols = footprint_cells(g, 0.625, 0.625, 0.1)  # centred in cell (2, 2), inside it
    assert list(zip(rows, cols, strict=False)) == [(2, 2)]
    rows, cols = footprint_cells(g, 0.5, 0.5, 0.1)      # on a cell corner: the four cells around it
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=False)) == [(1, 1), (1, 2), (2, 1), (2, 2)]
    rows, cols = footprint_cells(g, 0.1, 0.1, 1.0)      # clipped to the map
    assert rows.min() >= 0 and cols.min() >= 0 and rows.max() < g.rows and cols.max() < g.cols
    with pytest.raises(MapError):
        footprint_cells(g, float("nan"), 0.5, 0.1)


def test_centre_clearance_small():
    g = small_map()
    c = centre_clearance(g)
    k = c.shape[0] // g.rows
    assert c.shape == (g.rows * k, g.cols * k) and k == 5
    h = g.resolution / k
    # fine point at (0.375, 0.375) (cell (1,1) centre, wall faces at 0.25): 0.125 m
    a = int(0.375 / h)
    assert math.isclose(c[a, a], 0.125, abs_tol=1e-9)
    assert c[0, 0] == 0.0 and c[2 * k + 2, 4 * k + 2] == 0.0   # inside the border wall and the pillar


@settings(max_examples=200, deadline=None)
@given(x=st.floats(0.0, 1.999), y=st.floats(0.0, 1.499), r=st.floats(0.01, 0.8))
def test_footprint_cells_property(x, y, r):
    g = small_map()
    rows, cols = footprint_cells(g, x, y, r)
    cells = set(zip(rows.tolist(), cols.tolist(), strict=False))
    assert g.world_to_cell(x, y) in cells
    res = g.resolution
    for i in range(g.rows):
        for j in range(g.cols):
            dx = max(j * res - x, x - (j + 1) * res, 0.0)
            dy = max(i * res - y, y - (i + 1) * res, 0.0)
            d = math.hypot(dx, dy)
            if (i, j) in cells and (i, j) != g.world_to_cell(x, y):
                assert d < r
            if d < r - 1e-9:
                assert (i, j) in cells


def test_sample_free_pose(maps):
    g = maps[(MapFamily.CORRIDORS, 0)]
    rng = np.random.default_rng(5)
    avoid = [(g.start[0], g.start[1], 1.0)]
    for _ in range(20):
        x, y, yaw = sample_free_pose(g, rng, 0.3, avoid=avoid)
        assert is_pose_free(g, x, y, 0.3) and math.hypot(x - g.start[0], y - g.start[1]) >= 1.3
        assert g.reachable[g.world_to_cell(x, y)]
    with pytest.raises(MapError):
        sample_free_pose(g, rng, 5.0)
    assert sample_free_pose(g, np.random.default_rng(1), 0.3) == sample_free_pose(g, np.random.default_rng(1), 0.3)


# ---------------------------------------------------------------- rendering


def test_render_png(maps, tmp_path):
    g = maps[(MapFamily.ROOMS, 0)]
    traj = np.array([[g.start[0], g.start[1], 0.0], [g.start[0] + 0.5, g.start[1] + 0.2, 0.1]])
    visited = np.zeros(g.occupancy.shape, dtype=bool)
    visited[5:8, 5:8] = True
    seen = np.zeros_like(visited)
    seen[3:12, 3:12] = True
    out = tmp_path / "map.png"
    render_map_png(g, out, trajectory=traj, visited=visited, seen=seen, title="t")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    assert [p.name for p in tmp_path.iterdir()] == ["map.png"]   # no temp file left behind
    with pytest.raises(MapError) as e:
        render_map_png(g, tmp_path / "nope" / "map.png")
    assert "nope" in str(e.value)
    with pytest.raises(MapError):
        render_map_png(g, tmp_path / "bad.png", visited=np.zeros((3, 3), dtype=bool))
