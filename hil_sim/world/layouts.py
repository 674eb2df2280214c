"""Layout generators for the map families, in cells: a walls mask and box rectangles.

Pure functions of a seeded generator; `hil_sim.world.maps.generate_map` turns their output
into a GridMap. Every generator leaves passages of at least PASSAGE_M (3 cells).
"""

from __future__ import annotations

import math

import numpy as np

PASSAGE_M = 0.75       # narrowest gap any generator leaves (3 cells): robot diameter 0.35 m + margin
# Corridors are building corridors, 1.25-1.5 m: in a 0.75 m one a Kobuki's side IR sensors read
# 0.4 m all the way, and the paper's 0.5 m obstacle penalty would punish every step in it.
CORRIDOR_M = 1.25

Rect = tuple[int, int, int, int]   # r0, c0, r1, c1, end-exclusive


def _ncells(metres: float, res: float) -> int:
    return max(1, math.ceil(metres / res - 1e-9))


def _border(rows: int, cols: int) -> np.ndarray:
    occ = np.ones((rows, cols), dtype=bool)
    occ[1:-1, 1:-1] = False
    return occ


def _split_once(rng: np.random.Generator, occ: np.ndarray, rect: Rect, axis: int, min_room: int,
                door: int) -> list[Rect]:
    # work on a transposed view for vertical walls, so one code path handles both axes
    g = occ if axis == 0 else occ.T
    r0, c0, r1, c1 = rect if axis == 0 else (rect[1], rect[0], rect[3], rect[2])
    # a new wall must end on wall cells, never in an existing doorway, or it would narrow that door
    ks = [k for k in range(r0 + min_room, r1 - min_room) if g[k, c0 - 1] and g[k, c1]]
    if not ks:
        return []
    k = ks[int(rng.integers(len(ks)))]
    dw = min(c1 - c0, door + int(rng.integers(2)))
    d0 = c0 + int(rng.integers(c1 - c0 - dw + 1))
    g[k, c0:c1] = True
    g[k, d0:d0 + dw] = False
    halves = [(r0, c0, k, c1), (k + 1, c0, r1, c1)]
    return halves if axis == 0 else [(a[1], a[0], a[3], a[2]) for a in halves]


def layout_rooms(rng: np.random.Generator, rows: int, cols: int, res: float) -> tuple[np.ndarray, list[Rect]]:
    occ = _border(rows, cols)
    door, min_room = _ncells(PASSAGE_M, res), _ncells(2.0, res)
    stack: list[Rect] = [(1, 1, rows - 1, cols - 1)]
    while stack:
        rect = stack.pop()
        h, w = rect[2] - rect[0], rect[3] - rect[1]
        axes = [ax for ax, n in ((0, h), (1, w)) if n >= 2 * min_room + 1]
        # stop early now and then so room sizes vary, but never leave a hall above ~25 m^2
        if not axes or (h * w * res * res < 25.0 and rng.random() < 0.35):
            continue
        if len(axes) == 2 and rng.random() >= h / (h + w):   # cut the longer side more often
            axes.reverse()
        for axis in axes:
            halves = _split_once(rng, occ, rect, axis, min_room, door)
            if halves:
                stack.extend(halves)
                break
    return occ, []


def _bands(rng: np.random.Generator, n: int, wmin: int, wmax: int) -> list[tuple[int, int]]:
    """(start, width) of corridor bands along one axis, one wall cell between bands."""
    avail = n - 1                       # one border cell at the low end; each band is followed by a wall cell
    n_max, n_min = max(1, avail // (wmin + 1)), -(-avail // (wmax + 1))
    count = int(rng.integers(n_min, n_max + 1)) if n_min <= n_max else n_max
    widths = np.full(count, wmin)
    extra = avail - count * (wmin + 1)
    grow = min(extra, count * (wmax - wmin))
    for b in rng.permutation(np.repeat(np.arange(count), wmax - wmin))[:grow]:
        widths[b] += 1
    s = 1 + (extra - grow) // 2         # what widths cannot absorb thickens the border, both sides alike
    out = []
    for w in widths:
        out.append((s, int(w)))
        s += int(w) + 1
    return out


def _dfs_tree(rng: np.random.Generator, n_r: int, n_c: int) -> set[tuple[tuple[int, int], tuple[int, int]]]:
    seen = np.zeros((n_r, n_c), dtype=bool)
    cur = (int(rng.integers(n_r)), int(rng.integers(n_c)))
    seen[cur] = True
    stack, edges = [cur], set()
    while stack:
        a, b = stack[-1]
        nbrs = [(a + da, b + db) for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= a + da < n_r and 0 <= b + db < n_c and not seen[a + da, b + db]]
        if not nbrs:
            stack.pop()
            continue
        nxt = nbrs[int(rng.integers(len(nbrs)))]
        seen[nxt] = True
        edges.add((min((a, b), nxt), max((a, b), nxt)))
        stack.append(nxt)
    return edges


def _layout_maze(rng: np.random.Generator, rows: int, cols: int, res: float, wmin: int, wmax: int,
                 loops: bool) -> tuple[np.ndarray, list[Rect]]:
    rb, cb = _bands(rng, rows, wmin, wmax), _bands(rng, cols, wmin, wmax)
    edges = _dfs_tree(rng, len(rb), len(cb))
    if loops:
        every = [((a, b), (a + da, b + db)) for a in range(len(rb)) for b in range(len(cb))
                 for da, db in ((1, 0), (0, 1)) if a + da < len(rb) and b + db < len(cb)]
        closed = [e for e in every if e not in edges]
        n_open = int(round(len(closed) * rng.uniform(0.25, 0.4)))
        edges |= {closed[k] for k in rng.permutation(len(closed))[:n_open]}
    occ = np.ones((rows, cols), dtype=bool)
    for r0, h in rb:
        for c0, w in cb:
            occ[r0:r0 + h, c0:c0 + w] = False
    for (a, b), (a2, _b2) in edges:
        (r0, h), (c0, w) = rb[a], cb[b]
        if a2 > a:
            occ[r0 + h, c0:c0 + w] = False
        else:
            occ[r0:r0 + h, c0 + w] = False
    if loops:   # a post left standing alone where four corridors meet is clutter, not a wall
        for r0, h in rb[:-1]:
            for c0, w in cb[:-1]:
                i, j = r0 + h, c0 + w
                if not (occ[i - 1, j] or occ[i + 1, j] or occ[i, j - 1] or occ[i, j + 1]):
                    occ[i, j] = False
    return occ, []


def layout_corridors(rng, rows, cols, res):
    w = _ncells(CORRIDOR_M, res)
    return _layout_maze(rng, rows, cols, res, w, w + 1, loops=True)


def layout_dead_ends(rng, rows, cols, res):
    w = _ncells(CORRIDOR_M, res)
    return _layout_maze(rng, rows, cols, res, w, w, loops=False)


def layout_cluttered(rng: np.random.Generator, rows: int, cols: int, res: float) -> tuple[np.ndarray, list[Rect]]:
    occ, gap = _border(rows, cols), _ncells(CORRIDOR_M, res)
    lo, hi = _ncells(0.5, res), _ncells(1.5, res)
    target = int(round((rows - 2) * (cols - 2) * res * res * rng.uniform(0.12, 0.2)))
    taken = np.zeros_like(occ)
    boxes: list[Rect] = []

    def side_ok(free_cells: int) -> bool:   # flush against the wall, or a gap the robot can use
        return free_cells == 0 or free_cells >= gap

    for _ in range(60 * max(target, 1)):
        if len(boxes) >= target:
            break
        bh, bw = (int(v) for v in rng.integers(lo, hi + 1, 2))
        if bh > rows - 2 or bw > cols - 2:
            continue
        r0, c0 = int(rng.integers(1, rows - bh)), int(rng.integers(1, cols - bw))
        r1, c1 = r0 + bh, c0 + bw
        if not all(side_ok(d) for d in (r0 - 1, rows - 1 - r1, c0 - 1, cols - 1 - c1)):
            continue
        if taken[max(r0 - gap, 0):r1 + gap, max(c0 - gap, 0):c1 + gap].any():
            continue
        taken[r0:r1, c0:c1] = True
        boxes.append((r0, c0, r1, c1))
    return occ, boxes


# The paper's Gazebo world, on 0.25 m cells: 8 x 6 m, four wall segments, four boxes (nominal positions).
PAPER_SHAPE = (24, 32)
_PAPER_WALLS = ((1, 10, 14, 11), (12, 21, 13, 31), (17, 20, 23, 21), (6, 14, 7, 21))
_PAPER_BOXES = ((17, 4, 19, 6), (5, 4, 7, 6), (16, 25, 19, 27), (4, 25, 6, 28))


def layout_paper(rng: np.random.Generator, rows: int, cols: int, res: float) -> tuple[np.ndarray, list[Rect]]:
    s = 0.25 / res

    def sc(rect: Rect) -> tuple[int, ...]:
        return tuple(int(round(v * s)) for v in rect)

    occ = _border(rows, cols)
    for r0, c0, r1, c1 in map(sc, _PAPER_WALLS):
        occ[r0:r1, c0:c1] = True
    gap, jit = _ncells(PASSAGE_M, res), _ncells(0.5, res)
    boxes: list[Rect] = []
    for r0, c0, r1, c1 in map(sc, _PAPER_BOXES):
        offsets = [tuple(int(v) for v in rng.integers(-jit, jit + 1, 2)) for _ in range(20)] + [(0, 0)]
        for di, dj in offsets:
            a0, b0, a1, b1 = r0 + di, c0 + dj, r1 + di, c1 + dj
            if a0 >= 1 and b0 >= 1 and not occ[max(a0 - gap, 0):a1 + gap, max(b0 - gap, 0):b1 + gap].any():
                occ[a0:a1, b0:b1] = True
                boxes.append((a0, b0, a1, b1))
                break
    walls = occ.copy()
    for a0, b0, a1, b1 in boxes:
        walls[a0:a1, b0:b1] = False
    return walls, boxes


def merge_rects(mask: np.ndarray) -> list[Rect]:
    """Greedy maximal rectangles: grow right, then up; keep the better of the two scan orientations."""
    def scan(m: np.ndarray) -> list[Rect]:
        todo, out = m.copy(), []
        for i in range(m.shape[0]):
            for j in np.flatnonzero(todo[i]):
                if not todo[i, j]:
                    continue
                j1 = j + 1
                while j1 < m.shape[1] and todo[i, j1]:
                    j1 += 1
                i1 = i + 1
                while i1 < m.shape[0] and todo[i1, j:j1].all():
                    i1 += 1
                todo[i:i1, j:j1] = False
                out.append((i, int(j), i1, int(j1)))
        return out
    a, b = scan(mask), [(c0, r0, c1, r1) for r0, c0, r1, c1 in scan(mask.T)]
    return a if len(a) <= len(b) else b
