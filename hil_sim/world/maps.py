"""Seeded, grid-aligned indoor maps for a Kobuki-like robot to explore.

All static geometry sits on a grid of `resolution` (0.25 m) cells so that free cells are exact
for the coverage metric. Metres, origin at the map's lower-left corner, x right, y up; cell
(i, j) spans x in [j*res, (j+1)*res), y in [i*res, (i+1)*res); `occupancy[i, j]` is True for a
wall or static obstacle. The outer border is always wall.

Seed split (fixed, so results from different runs compare): TRAIN_SEEDS = range(0, 10_000) are
the only seeds training may draw; HELDOUT_SEEDS = range(10_000, 10_100) are kept for evaluation
on maps never trained on; any other seed in [0, SEED_MAX] is "other" (ad-hoc runs).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy import ndimage

from controller.errors import UserInputError
from hil_sim.world import layouts

TRAIN_SEEDS: range = range(0, 10_000)
HELDOUT_SEEDS: range = range(10_000, 10_100)
SEED_MAX = 2**31 - 1

_FINE_STEP = 0.05       # metres; fine grid for clearance and reachability
_START_MARGIN = 0.1     # start clearance beyond the robot radius
_START_DOCK_M = 2.0     # wanted start-to-dock distance, so docking is never trivially done at reset
_DOCK_OFFSET = 0.1      # dock body depth: front face this far out from the wall face
_DOCK_FRONT = (1.5, 0.75)   # depth, width of the approach area that must be free and reachable
_TRIES = 4000


class MapError(UserInputError):
    """Bad map input or a map request that cannot be met."""


class MapFamily(str, Enum):
    ROOMS = "rooms"
    CORRIDORS = "corridors"
    DEAD_ENDS = "dead_ends"
    CLUTTERED = "cluttered"
    PAPER = "paper"


def _is_real(v: object) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
            and math.isfinite(float(v)))


def _check(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        raise MapError(f"MapConfig.{name} = {value!r}: expected {expected}")


@dataclass(frozen=True)
class MapConfig:
    resolution: float = 0.25
    width_m: float = 10.0    # ignored by PAPER, which is fixed at 8 x 6 m
    height_m: float = 10.0
    wall_height: float = 0.8
    obstacle_height_range: tuple[float, float] = (0.4, 0.8)  # >= 0.4 m: the 0.3 m high depth camera must see boxes
    movable_obstacles: int = 0   # extra 0.3-0.5 m boxes NOT in occupancy, that the world may move in an episode
    robot_radius: float = 0.175

    def __post_init__(self) -> None:
        res = self.resolution
        _check(_is_real(res) and 0.05 <= res <= 0.5, "resolution", res, "a number of metres in [0.05, 0.5]")
        for name in ("width_m", "height_m"):
            v = getattr(self, name)
            _check(_is_real(v) and v >= 3.0, name, v, "a positive number of metres >= 3.0")
            _check(v <= 50.0, name, v, "at most 50.0 m")
            _check(abs(v - round(v / res) * res) <= 1e-9, name, v, f"a multiple of resolution {res}")
        _check(_is_real(self.wall_height) and 0.4 <= self.wall_height <= 5.0, "wall_height", self.wall_height,
               "a height in metres in [0.4, 5.0] (the 0.3 m high depth camera must see walls)")
        rng_ = self.obstacle_height_range
        ok = (isinstance(rng_, (tuple, list)) and len(rng_) == 2 and all(_is_real(v) for v in rng_)
              and 0.4 <= rng_[0] <= rng_[1] <= 5.0)
        _check(ok, "obstacle_height_range", rng_, "(low, high) metres with 0.4 <= low <= high <= 5.0")
        object.__setattr__(self, "obstacle_height_range", (float(rng_[0]), float(rng_[1])))  # hashable
        n = self.movable_obstacles
        _check(isinstance(n, (int, np.integer)) and not isinstance(n, (bool, np.bool_)) and 0 <= n <= 50,
               "movable_obstacles", n, "an int in [0, 50]")
        _check(_is_real(self.robot_radius) and 0.05 <= self.robot_radius <= 0.35, "robot_radius",
               self.robot_radius, "metres in [0.05, 0.35] (the robot must fit a 0.75 m doorway)")


@dataclass(frozen=True)
class Box:
    """An axis-aligned box standing on the floor; (x, y) is its centre."""
    x: float
    y: float
    half_x: float
    half_y: float
    height: float


@dataclass(frozen=True)
class DockSite:
    """A dock against a wall; (x, y) is the centre of its front face, yaw its outward normal.

    The robot is docked when its centre is at (x, y) + robot_radius * (cos yaw, sin yaw), facing yaw + pi.
    """
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, eq=False)
class GridMap:
    family: MapFamily
    seed: int
    resolution: float
    occupancy: np.ndarray
    walls: tuple[Box, ...]
    movable: tuple[Box, ...]
    dock: DockSite
    start: tuple[float, float, float]
    reachable: np.ndarray
    width_m: float
    height_m: float

    def __post_init__(self) -> None:
        # private read-only copies: the coverage denominator must not change under anyone's feet
        for name in ("occupancy", "reachable"):
            arr = np.array(getattr(self, name), dtype=bool)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if self.occupancy.ndim != 2 or self.reachable.shape != self.occupancy.shape:
            raise MapError(f"GridMap: occupancy {self.occupancy.shape} and reachable {self.reachable.shape} "
                           "must be 2-D arrays of the same shape")

    @property
    def rows(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def cols(self) -> int:
        return int(self.occupancy.shape[1])

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing (x, y); not clipped, so it may lie outside the map."""
        return int(math.floor(y / self.resolution)), int(math.floor(x / self.resolution))

    def cell_center(self, i: int, j: int) -> tuple[float, float]:
        return (j + 0.5) * self.resolution, (i + 0.5) * self.resolution


_LAYOUTS: dict[MapFamily, Callable[..., tuple[np.ndarray, list[layouts.Rect]]]] = {
    MapFamily.ROOMS: layouts.layout_rooms, MapFamily.CORRIDORS: layouts.layout_corridors,
    MapFamily.DEAD_ENDS: layouts.layout_dead_ends, MapFamily.CLUTTERED: layouts.layout_cluttered, MapFamily.PAPER: layouts.layout_paper,
}



# ---------------------------------------------------------------- geometry

def _fine_factor(res: float) -> int:
    return max(1, int(round(res / _FINE_STEP)))


def _clearance(occ: np.ndarray, res: float) -> np.ndarray:
    """Distance from each fine point (fine cell centre) to the nearest occupied cell's rectangle."""
    k = _fine_factor(res)
    fine = np.pad(occ.repeat(k, 0).repeat(k, 1), 1, constant_values=True)  # outside the map counts as occupied
    _, (ia, ib) = ndimage.distance_transform_edt(~fine, return_indices=True)
    a, b = np.indices(fine.shape)
    # the nearest occupied fine cell by centre carries the nearest boundary point here (axis-aligned
    # geometry), so measuring to its rectangle rather than its centre gives the boundary distance
    da = np.maximum(np.abs(a - ia) - 0.5, 0.0)
    db = np.maximum(np.abs(b - ib) - 0.5, 0.0)
    return (np.hypot(da, db) * (res / k))[1:-1, 1:-1]


def centre_clearance(grid: GridMap) -> np.ndarray:
    """float [rows*k, cols*k], k = shape[0] // rows (0.05 m points): distance from each fine point to the
    nearest occupied cell boundary (0 inside occupied cells). Point (a, b) is at ((b+0.5)h, (a+0.5)h), h = res/k."""
    return _clearance(grid.occupancy, grid.resolution)


def _nearest_occupied(occ: np.ndarray, res: float, xs: np.ndarray, ys: np.ndarray, reach: float) -> np.ndarray:
    """Exact distance from each point to the nearest occupied cell within `reach` (inf if none)."""
    m = int(math.ceil(reach / res)) + 1
    d = np.arange(-m, m + 1)
    ii = np.floor(ys / res).astype(np.int64)[:, None, None] + d[None, :, None]
    jj = np.floor(xs / res).astype(np.int64)[:, None, None] + d[None, None, :]
    inside = (ii >= 0) & (ii < occ.shape[0]) & (jj >= 0) & (jj < occ.shape[1])
    hit = np.zeros(np.broadcast(ii, jj).shape, dtype=bool)
    ib, jb = np.broadcast_arrays(ii, jj)
    hit[inside] = occ[ib[inside], jb[inside]]
    x, y = xs[:, None, None], ys[:, None, None]
    dx = np.maximum(np.maximum(jj * res - x, x - (jj + 1) * res), 0.0)
    dy = np.maximum(np.maximum(ii * res - y, y - (ii + 1) * res), 0.0)
    return np.where(hit, np.hypot(dx, dy), np.inf).min(axis=(1, 2))


def _discs_free(occ: np.ndarray, res: float, xs: np.ndarray, ys: np.ndarray, c: float) -> np.ndarray:
    xs, ys = np.asarray(xs, dtype=float).ravel(), np.asarray(ys, dtype=float).ravel()
    h, w = occ.shape[0] * res, occ.shape[1] * res
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs - c >= 0) & (xs + c <= w) & (ys - c >= 0) & (ys + c <= h)
    out = np.zeros(xs.shape, dtype=bool)
    if ok.any():   # touching a wall (distance == c) is free: overlap means a shared interior
        out[ok] = _nearest_occupied(occ, res, xs[ok], ys[ok], c) >= c
    return out


def _check_clearance(name: str, c: float) -> float:
    if not _is_real(c) or c < 0:
        raise MapError(f"{name} = {c!r}: expected a non-negative number of metres")
    return float(c)


def is_pose_free(grid: GridMap, x: float, y: float, clearance: float) -> bool:
    """The disc of radius `clearance` at (x, y) lies inside the map and overlaps no occupied cell."""
    c = _check_clearance("clearance", clearance)
    return bool(_discs_free(grid.occupancy, grid.resolution, np.array([x]), np.array([y]), c)[0])


def footprint_cells(grid: GridMap, x: float, y: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells whose rectangle shares interior with the disc (plus the centre's cell), clipped."""
    r, res = _check_clearance("radius", radius), grid.resolution
    if not (_is_real(x) and _is_real(y)):
        raise MapError(f"footprint_cells: centre ({x!r}, {y!r}): expected finite metres")
    i0, i1 = max(int(math.floor((y - r) / res)), 0), min(int(math.floor((y + r) / res)), grid.rows - 1)
    j0, j1 = max(int(math.floor((x - r) / res)), 0), min(int(math.floor((x + r) / res)), grid.cols - 1)
    if i0 > i1 or j0 > j1:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
    dx = np.maximum(np.maximum(jj * res - x, x - (jj + 1) * res), 0.0)
    dy = np.maximum(np.maximum(ii * res - y, y - (ii + 1) * res), 0.0)
    keep = (np.hypot(dx, dy) < r) | ((ii == math.floor(y / res)) & (jj == math.floor(x / res)))
    return ii[keep].astype(np.int64), jj[keep].astype(np.int64)


def sample_free_pose(grid: GridMap, rng: np.random.Generator, clearance: float,
                     avoid: Sequence[tuple[float, float, float]] = ()) -> tuple[float, float, float]:
    """A uniformly drawn pose in a reachable cell whose `clearance` disc is free and clear of the
    `avoid` discs (x, y, radius); yaw uniform in [-pi, pi). MapError after a bounded number of tries."""
    c = _check_clearance("clearance", clearance)
    discs = np.asarray(list(avoid), dtype=float).reshape(-1, 3)
    cells = np.flatnonzero(grid.reachable)
    res, batch = grid.resolution, 256
    for _ in range(_TRIES // batch if cells.size else 0):
        i, j = np.divmod(rng.choice(cells, batch), grid.cols)
        xs, ys = (j + rng.random(batch)) * res, (i + rng.random(batch)) * res
        ok = _discs_free(grid.occupancy, res, xs, ys, c)
        for ax, ay, ar in discs:
            ok &= np.hypot(xs - ax, ys - ay) >= c + ar
        if ok.any():
            k = int(np.flatnonzero(ok)[0])
            return float(xs[k]), float(ys[k]), float(rng.uniform(-math.pi, math.pi))
    raise MapError(f"sample_free_pose: no pose with clearance {c} m clear of {len(discs)} avoid discs found "
                   f"in {_TRIES} tries on {grid.family.value} seed {grid.seed}")


# ---------------------------------------------------------------- start, dock, movable boxes

def _rect_slices(occ_shape: tuple[int, int], res: float, x0: float, y0: float, x1: float, y1: float):
    """Cells sharing interior with [x0, x1] x [y0, y1], or None if it leaves the map."""
    i0, i1 = math.floor(y0 / res + 1e-9), math.ceil(y1 / res - 1e-9)
    j0, j1 = math.floor(x0 / res + 1e-9), math.ceil(x1 / res - 1e-9)
    if i0 < 0 or j0 < 0 or i1 > occ_shape[0] or j1 > occ_shape[1]:
        return None
    return np.s_[i0:i1, j0:j1]


def _dock_area(x: float, y: float, yaw: float, depth: float, width: float) -> tuple[float, float, float, float]:
    """Axis-aligned rectangle from the wall face behind dock front (x, y) to `depth` beyond the front."""
    c, s = round(math.cos(yaw)), round(math.sin(yaw))
    far, back = depth, -_DOCK_OFFSET
    xs = (x + c * back - abs(s) * width / 2, x + c * far + abs(s) * width / 2)
    ys = (y + s * back - abs(c) * width / 2, y + s * far + abs(c) * width / 2)
    return min(xs), min(ys), max(xs), max(ys)


def _place_dock(rng, walls, occ, reach, comp, res, radius) -> DockSite:
    k = _fine_factor(res)
    pad = np.pad(walls, 2)     # so the shifted look-ups below never wrap
    for depth in (_DOCK_FRONT[0], 1.0, 0.5):    # shorter approach areas only when a tiny map leaves no choice
        sites = []
        for di, dj, yaw in ((0, -1, 0.0), (-1, 0, math.pi / 2), (0, 1, math.pi), (1, 0, -math.pi / 2)):
            # the dock body is 0.3 m wide, wider than a cell: it needs wall behind the cell and both neighbours
            backed = ~occ
            for t in (-1, 0, 1):
                oi, oj = 2 + di + t * dj, 2 + dj + t * di
                backed &= pad[oi:oi + occ.shape[0], oj:oj + occ.shape[1]]
            for i, j in np.argwhere(backed):
                x = (j + 0.5 + dj * 0.5) * res - dj * _DOCK_OFFSET
                y = (i + 0.5 + di * 0.5) * res - di * _DOCK_OFFSET
                sl = _rect_slices(occ.shape, res, *_dock_area(x, y, yaw, depth, _DOCK_FRONT[1]))
                if sl is None or occ[sl].any() or not reach[sl].all():
                    continue
                px, py = x + radius * math.cos(yaw), y + radius * math.sin(yaw)
                if comp[int(py / res * k), int(px / res * k)]:
                    sites.append(DockSite(float(x), float(y), yaw))
        if sites:
            return sites[int(rng.integers(len(sites)))]
    raise MapError("no wall with a free, reachable approach area for the dock")


def _rect_gap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return math.hypot(dx, dy) if dx or dy else -1.0


def _place_movable(rng, config, occ, reach, clear, start, dock) -> tuple[Box, ...]:
    res, r = config.resolution, config.robot_radius
    h = res / _fine_factor(res)
    lo, hi = config.obstacle_height_range
    keep_out = [_dock_area(dock.x, dock.y, dock.yaw, _DOCK_FRONT[0], _DOCK_FRONT[1])]
    gaps = [0.05]
    start_pt = (start[0], start[1], start[0], start[1])
    circ_max = math.hypot(0.25, 0.25)
    # prefer spots that leave the robot a way round; settle for any free spot if there are none
    roomy, tight = np.argwhere(clear >= circ_max + 2 * r + _START_MARGIN), np.argwhere(clear >= circ_max + 0.02)
    boxes: list[Box] = []
    for _ in range(config.movable_obstacles):
        for t in range(_TRIES if len(tight) else 0):
            pts = roomy if (t < 200 and len(roomy)) else tight
            hx, hy = (float(v) for v in rng.uniform(0.15, 0.25, 2))
            a, b = pts[int(rng.integers(len(pts)))]
            x, y = (b + 0.5) * h, (a + 0.5) * h
            rect = (x - hx, y - hy, x + hx, y + hy)
            sl = _rect_slices(occ.shape, res, *rect)
            if (sl is None or not reach[sl].all() or _rect_gap(rect, start_pt) < r + _START_MARGIN
                    or any(_rect_gap(rect, o) < g for o, g in zip(keep_out, gaps, strict=False))):
                continue
            boxes.append(Box(float(x), float(y), hx, hy, float(rng.uniform(lo, hi))))
            keep_out.append(rect)
            gaps.append(0.1)
            break
        else:
            raise MapError(f"MapConfig.movable_obstacles = {config.movable_obstacles}: could place only "
                           f"{len(boxes)} boxes on reachable free space")
    return tuple(boxes)


def _parse(family: MapFamily | str, seed: int) -> tuple[MapFamily, int]:
    valid = ", ".join(repr(f.value) for f in MapFamily)
    try:
        fam = family if isinstance(family, MapFamily) else MapFamily(str(family).lower())
    except ValueError:
        raise MapError(f"family = {family!r}: expected one of {valid}") from None
    if (not isinstance(seed, (int, np.integer)) or isinstance(seed, (bool, np.bool_))
            or not 0 <= seed <= SEED_MAX):
        raise MapError(f"seed = {seed!r}: expected an int in [0, {SEED_MAX}]")
    return fam, int(seed)


def split_of(seed: int) -> str:
    """"train", "heldout" or "other" (see the module docstring for the fixed split)."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, (bool, np.bool_)):
        raise MapError(f"seed = {seed!r}: expected an int")
    return "train" if seed in TRAIN_SEEDS else "heldout" if seed in HELDOUT_SEEDS else "other"


def generate_map(family: MapFamily | str, seed: int, config: MapConfig = MapConfig()) -> GridMap:
    """The map of `family` for `seed`: deterministic in (family, seed, config)."""
    fam, seed = _parse(family, seed)
    if not isinstance(config, MapConfig):
        raise MapError(f"config = {config!r}: expected a MapConfig")
    res, r = config.resolution, config.robot_radius
    rng = np.random.default_rng(seed)
    if fam is MapFamily.PAPER:
        rows, cols = (int(round(n * 0.25 / res)) for n in layouts.PAPER_SHAPE)
    else:
        rows, cols = int(round(config.height_m / res)), int(round(config.width_m / res))
    walls, rects = _LAYOUTS[fam](rng, rows, cols, res)
    occ = walls.copy()
    for r0, c0, r1, c1 in rects:
        occ[r0:r1, c0:c1] = True
    lo, hi = config.obstacle_height_range
    boxes = [Box((c0 + c1) * res / 2, (r0 + r1) * res / 2, (c1 - c0) * res / 2, (r1 - r0) * res / 2,
                 config.wall_height) for r0, c0, r1, c1 in layouts.merge_rects(walls)]
    boxes += [Box((c0 + c1) * res / 2, (r0 + r1) * res / 2, (c1 - c0) * res / 2, (r1 - r0) * res / 2,
                  float(rng.uniform(lo, hi))) for r0, c0, r1, c1 in rects]

    # The start goes in the largest region with start clearance; reachability is the robot-radius
    # component around it, so it does not depend on where in that region the start lands.
    k, h = _fine_factor(res), res / _fine_factor(res)
    clear = _clearance(occ, res)
    lab, n = ndimage.label(clear >= r + _START_MARGIN + 1e-9, structure=np.ones((3, 3)))
    if n == 0:
        raise MapError(f"{fam.value} seed {seed}: no room for a robot of radius {r} m")
    region = lab == int(np.argmax(np.bincount(lab.ravel())[1:]) + 1)
    clab, _ = ndimage.label(clear > r, structure=np.ones((3, 3)))
    comp = clab == clab[tuple(np.argwhere(region)[0])]
    q = int(r / h)
    disc = np.hypot(*np.mgrid[-q:q + 1, -q:q + 1]) * h <= r
    swept = ndimage.binary_dilation(comp, structure=disc)
    reach = swept.reshape(rows, k, cols, k).any(axis=(1, 3)) & ~occ

    dock = _place_dock(rng, walls, occ, reach, comp, res, r)
    pts = np.argwhere(region)
    px, py = (pts[:, 1] + 0.5) * h, (pts[:, 0] + 0.5) * h
    dist = np.hypot(px - dock.x, py - dock.y)
    far = np.flatnonzero(dist >= min(_START_DOCK_M, 0.8 * dist.max()))
    for p in rng.permutation(far)[:64]:   # the fine field is near exact; confirm with the exact test
        if _discs_free(occ, res, px[p:p + 1], py[p:p + 1], r + _START_MARGIN)[0]:
            start = (float(px[p]), float(py[p]), float(rng.uniform(-math.pi, math.pi)))
            break
    else:
        raise MapError(f"{fam.value} seed {seed}: no start pose with clearance {r + _START_MARGIN} m")
    movable = _place_movable(rng, config, occ, reach, np.where(comp, clear, 0.0), start, dock)
    return GridMap(fam, seed, res, occ, tuple(boxes), movable, dock, start, reach, cols * res, rows * res)


def render_map_png(grid: GridMap, path: str | os.PathLike, *, trajectory: np.ndarray | None = None,
                   visited: np.ndarray | None = None, seen: np.ndarray | None = None,
                   movable: Sequence[Box] | None = None, title: str | None = None) -> None:
    """Write a PNG of the map (see hil_sim.world.map_render; matplotlib is imported only when drawing)."""
    from hil_sim.world.map_render import render_map_png as _render
    _render(grid, path, trajectory=trajectory, visited=visited, seen=seen, movable=movable, title=title)
