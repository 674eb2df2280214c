"""The grid map and questions about its free space: where a robot of a given clearance fits,
which cells its footprint covers, a seeded free pose.

All static geometry sits on a grid of `resolution` (0.25 m) cells so that free cells are exact
for the coverage metric. Metres, origin at the map's lower-left corner, x right, y up; cell
(i, j) spans x in [j*res, (j+1)*res), y in [i*res, (i+1)*res); `occupancy[i, j]` is True for a
wall or static obstacle. The outer border is always wall. hil_sim/world/maps.py generates maps;
hil_sim/world/map_render.py draws them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy import ndimage

from controller.errors import UserInputError

_FINE_STEP = 0.05       # metres; fine grid for clearance and reachability
SAMPLE_TRIES = 4000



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



def fine_factor(res: float) -> int:
    return max(1, int(round(res / _FINE_STEP)))


def clearance_field(occ: np.ndarray, res: float) -> np.ndarray:
    """Distance from each fine point (fine cell centre) to the nearest occupied cell's rectangle."""
    k = fine_factor(res)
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
    return clearance_field(grid.occupancy, grid.resolution)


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


def discs_free(occ: np.ndarray, res: float, xs: np.ndarray, ys: np.ndarray, c: float) -> np.ndarray:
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
    return bool(discs_free(grid.occupancy, grid.resolution, np.array([x]), np.array([y]), c)[0])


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
    for _ in range(SAMPLE_TRIES // batch if cells.size else 0):
        i, j = np.divmod(rng.choice(cells, batch), grid.cols)
        xs, ys = (j + rng.random(batch)) * res, (i + rng.random(batch)) * res
        ok = discs_free(grid.occupancy, res, xs, ys, c)
        for ax, ay, ar in discs:
            ok &= np.hypot(xs - ax, ys - ay) >= c + ar
        if ok.any():
            k = int(np.flatnonzero(ok)[0])
            return float(xs[k]), float(ys[k]), float(rng.uniform(-math.pi, math.pi))
    raise MapError(f"sample_free_pose: no pose with clearance {c} m clear of {len(discs)} avoid discs found "
                   f"in {SAMPLE_TRIES} tries on {grid.family.value} seed {grid.seed}")


# ---------------------------------------------------------------- start, dock, movable boxes
