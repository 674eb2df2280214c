"""PNG rendering of a GridMap with an episode's trajectory and coverage overlays.

Uses matplotlib's object API with the Agg canvas, never pyplot: no global figure state, safe in
worker processes and without a display.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from controller.validation import write_atomic
from hil_sim.world.grid import Box, GridMap, MapError

_FREE = (1.0, 1.0, 1.0)
_WALL = (0.0, 0.0, 0.0)
_SEEN = (0.75, 0.87, 1.0)
VISITED = (0.70, 0.93, 0.70)   # also the HIL trajectory PNG's (hil_sim/standin/summary.py)
_MOVABLE = "#8c8c8c"
_DOCK = "#ff8c00"
_START = "#d62728"
_TRAJ = "#1f3fbf"


def _mask(name: str, arr: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    if arr is None:
        return None
    m = np.asarray(arr)
    if m.shape != shape:
        raise MapError(f"render_map_png: {name} has shape {m.shape}: expected the map's {shape}")
    return m.astype(bool)


def _target_dir(path: str | os.PathLike) -> str:
    d = os.path.dirname(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise MapError(f"render_map_png: cannot write {os.fspath(path)!r}: directory {d!r} "
                       "does not exist or is not writable")
    return d


def render_map_png(grid: GridMap, path: str | os.PathLike, *, trajectory: np.ndarray | None = None,
                   visited: np.ndarray | None = None, seen: np.ndarray | None = None,
                   movable: Sequence[Box] | None = None, title: str | None = None) -> None:
    """Write the map as a PNG, atomically (a reader never sees a half-written file).

    Walls and static obstacles black, free white, seen cells light blue, visited light green (over
    seen), movable boxes grey (`movable`, or the map's initial ones when None), the dock orange with
    an arrow along its yaw, the start a red triangle pointing along its yaw, `trajectory` ([N, 2] or
    [N, 3] x, y[, yaw]) a thin blue line.
    """
    _target_dir(path)   # checked before the figure is drawn
    shape = grid.occupancy.shape
    seen_m, visited_m = _mask("seen", seen, shape), _mask("visited", visited, shape)
    traj = None
    if trajectory is not None:
        traj = np.asarray(trajectory, dtype=float)
        if traj.ndim != 2 or traj.shape[1] not in (2, 3):
            raise MapError(f"render_map_png: trajectory has shape {traj.shape}: expected [N, 2] or [N, 3]")
    boxes = grid.movable if movable is None else tuple(movable)

    img = np.empty(shape + (3,))
    img[:] = _FREE
    if seen_m is not None:
        img[seen_m] = _SEEN
    if visited_m is not None:
        img[visited_m] = VISITED
    img[grid.occupancy] = _WALL

    w, h = grid.width_m, grid.height_m
    fig = Figure(figsize=(2.8 + 6.0 * w / h, 6.4), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(img, origin="lower", extent=(0.0, w, 0.0, h), interpolation="nearest")
    for b in boxes:
        ax.add_patch(Rectangle((b.x - b.half_x, b.y - b.half_y), 2 * b.half_x, 2 * b.half_y,
                               facecolor=_MOVABLE, edgecolor="#404040", linewidth=0.8))
    if traj is not None and len(traj):
        ax.plot(traj[:, 0], traj[:, 1], color=_TRAJ, linewidth=0.8)
    d = grid.dock
    arrow = 0.5
    ax.annotate("", xy=(d.x + arrow * math.cos(d.yaw), d.y + arrow * math.sin(d.yaw)), xytext=(d.x, d.y),
                arrowprops=dict(arrowstyle="->", color=_DOCK, linewidth=1.5))
    ax.plot([d.x], [d.y], marker="s", markersize=8, color=_DOCK, markeredgecolor="black", linestyle="none")
    sx, sy, syaw = grid.start
    # marker (3, 0, angle) is a triangle pointing up (+y) rotated by angle degrees
    ax.plot([sx], [sy], marker=(3, 0, math.degrees(syaw) - 90.0), markersize=10, color=_START,
            markeredgecolor="black", linestyle="none")

    ax.set_xlim(0.0, w)
    ax.set_ylim(0.0, h)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title if title is not None else f"{grid.family.value} seed {grid.seed}")
    handles = [Patch(facecolor=_WALL, label="wall / obstacle"), Patch(facecolor=_FREE, edgecolor="0.6", label="free")]
    if seen_m is not None:
        handles.append(Patch(facecolor=_SEEN, label="seen"))
    if visited_m is not None:
        handles.append(Patch(facecolor=VISITED, label="visited"))
    if boxes:
        handles.append(Patch(facecolor=_MOVABLE, edgecolor="#404040", label="movable box"))
    handles += [Line2D([], [], marker="s", color=_DOCK, markeredgecolor="black", linestyle="none", label="dock"),
                Line2D([], [], marker="^", color=_START, markeredgecolor="black", linestyle="none", label="start")]
    if traj is not None:
        handles.append(Line2D([], [], color=_TRAJ, linewidth=0.8, label="trajectory"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=9)

    try:
        write_atomic(path, lambda f: fig.savefig(f, format="png"))
    except OSError as e:
        raise MapError(f"render_map_png: cannot write {os.fspath(path)!r}: {e}") from e
