"""Seeded, grid-aligned indoor maps for a Kobuki-like robot to explore (the grid itself and its
free-space queries are in hil_sim/world/grid.py; drawing is hil_sim/world/map_render.py).

Seed split (fixed, so results from different runs compare): TRAIN_SEEDS = range(0, 10_000) are
the only seeds training may draw; HELDOUT_SEEDS = range(10_000, 10_100) are kept for evaluation
on maps never trained on; any other seed in [0, SEED_MAX] is "other" (ad-hoc runs). Within the
held-out seeds, `mmqn eval` reports on the first ones (10000 on) and the HIL tests drive
10000-10003; models are chosen on VALIDATION_SEEDS (the sweep's coverage), which neither uses.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy import ndimage

from hil_sim.world import layouts
from hil_sim.world.grid import (
    SAMPLE_TRIES,
    Box,
    DockSite,
    GridMap,
    MapConfig,
    MapError,
    MapFamily,
    clearance_field,
    discs_free,
    fine_factor,
)

TRAIN_SEEDS: range = range(0, 10_000)
HELDOUT_SEEDS: range = range(10_000, 10_100)
VALIDATION_SEEDS: range = range(10_040, 10_060)
SEED_MAX = 2**31 - 1

_START_MARGIN = 0.1     # start clearance beyond the robot radius
_START_DOCK_M = 2.0     # wanted start-to-dock distance, so docking is never trivially done at reset
_DOCK_OFFSET = 0.1      # dock body depth: front face this far out from the wall face
_DOCK_FRONT = (1.5, 0.75)   # depth, width of the approach area that must be free and reachable


_LAYOUTS: dict[MapFamily, Callable[..., tuple[np.ndarray, list[layouts.Rect]]]] = {
    MapFamily.ROOMS: layouts.layout_rooms, MapFamily.CORRIDORS: layouts.layout_corridors,
    MapFamily.DEAD_ENDS: layouts.layout_dead_ends, MapFamily.CLUTTERED: layouts.layout_cluttered,
    MapFamily.PAPER: layouts.layout_paper,
}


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
    k = fine_factor(res)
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
    h = res / fine_factor(res)
    lo, hi = config.obstacle_height_range
    keep_out = [_dock_area(dock.x, dock.y, dock.yaw, _DOCK_FRONT[0], _DOCK_FRONT[1])]
    gaps = [0.05]
    start_pt = (start[0], start[1], start[0], start[1])
    circ_max = math.hypot(0.25, 0.25)
    # prefer spots that leave the robot a way round; settle for any free spot if there are none
    roomy, tight = np.argwhere(clear >= circ_max + 2 * r + _START_MARGIN), np.argwhere(clear >= circ_max + 0.02)
    boxes: list[Box] = []
    for _ in range(config.movable_obstacles):
        for t in range(SAMPLE_TRIES if len(tight) else 0):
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
    k, h = fine_factor(res), res / fine_factor(res)
    clear = clearance_field(occ, res)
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
        if discs_free(occ, res, px[p:p + 1], py[p:p + 1], r + _START_MARGIN)[0]:
            start = (float(px[p]), float(py[p]), float(rng.uniform(-math.pi, math.pi)))
            break
    else:
        raise MapError(f"{fam.value} seed {seed}: no start pose with clearance {r + _START_MARGIN} m")
    movable = _place_movable(rng, config, occ, reach, np.where(comp, clear, 0.0), start, dock)
    return GridMap(fam, seed, res, occ, tuple(boxes), movable, dock, start, reach, cols * res, rows * res)
