"""From raw depth and IR readings to the paper's 80-value perception vector.

One implementation for training and the robot (docs/design.md §2): the gymnasium env, the
HIL node and the on-robot controller all call these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PerceptionConfig:
    columns: int = 80
    rows: int = 60
    band_rows: tuple[int, int] = (40, 60)       # rows 40-60 of the 80 x 60 image, end exclusive
    min_range: float = 0.5                      # the depth camera's valid range
    max_range: float = 5.0
    ir_threshold: float = 0.5                   # an IR reading below this replaces its columns
    # Columns covered by the left, centre and right IR sensors (end exclusive).
    ir_sections: tuple[tuple[int, int], ...] = ((0, 20), (20, 60), (60, 80))


@dataclass(frozen=True)
class Perception:
    ranges: np.ndarray   # (columns,) metres; unknown columns hold max_range
    unknown: np.ndarray  # (columns,) bool: no valid depth and no IR override


def valid_depth(depth: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """NaN, 0, +-Inf, negatives and out-of-range values are no return (REP 118)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth >= cfg.min_range) & (depth <= cfg.max_range)


def block_edges(size: int, blocks: int) -> np.ndarray:
    """Start index of each of `blocks` near-equal blocks over `size` pixels (any size >= blocks):
    pixel j is in block floor(j * blocks / size), so block b starts at ceil(b * size / blocks)."""
    return -((np.arange(blocks) * -size) // blocks)


def band_minimum(depth: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """Per column of the 80 x 60 grid, the nearest valid return in the band; NaN where none.

    Any resolution works: each of the 80 x 60 cells is the minimum over its block of
    valid pixels (so a thin pole is never averaged away; for sizes that do not divide
    evenly the blocks differ by one pixel), and only the image rows inside the band are
    read. Raises ValueError for an image that is not 2-D, not a float or unsigned
    integer type, or smaller than 80 x 60.
    """
    if depth.ndim != 2:
        raise ValueError(f"depth image of shape {depth.shape}: expected a 2-D array (rows, columns)")
    height, width = depth.shape
    if height < cfg.rows or width < cfg.columns:
        raise ValueError(f"depth image {width} x {height}: expected at least {cfg.columns} x {cfg.rows} pixels")
    if depth.dtype.kind not in "fu":
        raise ValueError(f"depth image of dtype {depth.dtype}: expected float metres or uint16 millimetres")
    r0, r1 = cfg.band_rows
    band = depth[-((r0 * -height) // cfg.rows):-((r1 * -height) // cfg.rows)]  # block_edges() of those rows
    if band.dtype.kind == "u":  # 16UC1 millimetres (REP 118: 0 = no return)
        band = band.astype(np.float32) * np.float32(0.001)
    # NaN fails both comparisons and +-Inf one of them, so this one mask is valid_depth().
    keep = band >= cfg.min_range
    keep &= band <= cfg.max_range
    rows_min = np.where(keep, band, np.float32(np.inf)).min(axis=0)
    if width == cfg.columns:
        per_column = rows_min
    elif width % cfg.columns == 0:
        per_column = rows_min.reshape(cfg.columns, width // cfg.columns).min(axis=1)
    else:
        per_column = np.minimum.reduceat(rows_min, block_edges(width, cfg.columns))
    per_column = per_column.astype(np.float32, copy=False)
    per_column[per_column == np.inf] = np.nan
    return per_column


def fuse(band: np.ndarray, ir: np.ndarray, cfg: PerceptionConfig) -> Perception:
    """The paper's fusion on a band minimum (NaN = no return): see `override_with_ir`."""
    unknown = np.isnan(band)
    ranges = band.astype(np.float32, copy=True)
    ranges[unknown] = cfg.max_range
    return override_with_ir(ranges, unknown, ir, cfg)


def override_with_ir(ranges: np.ndarray, unknown: np.ndarray, ir: np.ndarray, cfg: PerceptionConfig) -> Perception:
    """An IR reading under the threshold replaces its columns (modifies `ranges` and `unknown`).

    `ranges` holds max_range where `unknown`. REP 117: -Inf is closer than the sensor's
    minimum (taken as 0 m), +Inf is nothing in range, NaN is no reading (no override).
    """
    for (c0, c1), reading in zip(cfg.ir_sections, np.asarray(ir, dtype=np.float64).tolist(), strict=False):
        value = 0.0 if reading == -math.inf else reading
        if value < cfg.ir_threshold:  # False for NaN and +Inf
            ranges[c0:c1] = max(value, 0.0)
            unknown[c0:c1] = False
    return Perception(ranges=ranges, unknown=unknown)


def perceive(depth: np.ndarray, ir: np.ndarray, cfg: PerceptionConfig) -> Perception:
    return fuse(band_minimum(depth, cfg), ir, cfg)
