"""What the IR rangers and the camera saw close by, remembered after it leaves their view.

The camera (±29°, and only from 0.5 m) and the IR beams (0°, ±30°) see nothing beside the
robot. A wall corner that a side beam saw within a few centimetres of the rim, or that the
camera saw on its way past, is still there after a turn or a few steps have taken it out of
view, and a forward step then clips it: the grazes the shield alone let through
(models/REPORT.md). NearField keeps those returns as points in the robot frame for a few
seconds, carries them along by the motion the controller commanded (no odometry is
subscribed, docs/design.md §3; over a few seconds dead reckoning from the commands is close enough),
and says when one of them lies in the path a forward step would sweep.

Pure numpy; the controller core and the evaluation share it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.actions import LEFT, RIGHT


@dataclass(frozen=True)
class NearFieldConfig:
    """No defaults: controller.core.config.ControllerConfig holds them (robot_radius,
    near_field_memory_s and its near_field_* fields) and builds this with near_field_config()."""
    robot_radius: float                   # m, centre to rim, where the IR rangers sit
    bearings_deg: tuple[float, float, float]   # left, centre, right (REP 103)
    min_range: float                      # an IR -Inf (closer than this) is put at half of it
    near_range: float                     # returns beyond this, from the rim, are not kept
    margin: float                         # lateral clearance beyond the radius
    ahead: float                          # m of forward travel a kept point must leave free
    memory_s: float                       # how long a point is kept (0: off)
    # The depth camera: its returns nearer than depth_near are kept too (the nearest of each
    # block of column_stride columns).
    camera_hfov_deg: float
    camera_forward: float                 # m, lens ahead of the robot's centre
    depth_near: float
    column_stride: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.memory_s) and self.memory_s >= 0):
            raise ValueError(f"NearFieldConfig.memory_s = {self.memory_s!r}: expected seconds >= 0 (0: off)")
        for name in ("robot_radius", "min_range", "near_range", "ahead", "depth_near"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"NearFieldConfig.{name} = {value!r}: expected a finite number > 0")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"NearFieldConfig.margin = {self.margin!r}: expected a finite number >= 0")
        if len(self.bearings_deg) != 3 or not all(math.isfinite(b) for b in self.bearings_deg):
            raise ValueError(f"NearFieldConfig.bearings_deg = {self.bearings_deg!r}: expected three finite bearings")
        if not (math.isfinite(self.camera_hfov_deg) and 1.0 <= self.camera_hfov_deg <= 170.0):
            raise ValueError(f"NearFieldConfig.camera_hfov_deg = {self.camera_hfov_deg!r}: "
                             "expected degrees in [1, 170]")
        if not (math.isfinite(self.camera_forward) and self.camera_forward >= 0):
            raise ValueError(f"NearFieldConfig.camera_forward = {self.camera_forward!r}: expected metres >= 0")
        if not (isinstance(self.column_stride, int) and self.column_stride >= 1):
            raise ValueError(f"NearFieldConfig.column_stride = {self.column_stride!r}: expected an integer >= 1")


class NearField:
    """Kept returns as points (x ahead, y left, age) in the robot frame, in three flat arrays."""

    def __init__(self, cfg: NearFieldConfig) -> None:
        self.cfg = cfg
        self._bearings = np.radians(np.asarray(cfg.bearings_deg, dtype=np.float64))
        self._tan_for: int | None = None             # the column count _tangents() was built for
        self.reset()

    def reset(self) -> None:
        self._x = self._y = self._age = np.empty(0)

    @property
    def points(self) -> np.ndarray:
        """[N, 3]: x, y in metres, age in seconds (a copy)."""
        return np.column_stack([self._x, self._y, self._age])

    def _keep(self, x: np.ndarray, y: np.ndarray) -> None:
        self._x = np.concatenate([self._x, x])
        self._y = np.concatenate([self._y, y])
        self._age = np.concatenate([self._age, np.zeros(len(x))])

    def observe(self, ir: np.ndarray, ranges: np.ndarray | None = None, depth_min: float = 0.5) -> None:
        """Keep each IR return within near_range of the rim (REP 117: -Inf closer than min_range;
        +Inf and NaN keep nothing) and, from the fused `ranges` (distances along the optical
        axis, column 0 the left), the camera's returns in [depth_min, depth_near): below
        depth_min a column holds an IR override, which the IR points already carry."""
        if self.cfg.memory_s == 0.0:
            return
        r = np.asarray(ir, dtype=np.float64)
        if r.shape != (3,):
            raise ValueError(f"NearField.observe: ir has shape {r.shape}: expected (3,) left, centre, right")
        close = np.where(r == -np.inf, 0.5 * self.cfg.min_range, r)
        keep = np.isfinite(close) & (close <= self.cfg.near_range)
        xs, ys = [], []
        if keep.any():
            d = self.cfg.robot_radius + close[keep]
            b = self._bearings[keep]
            xs.append(d * np.cos(b))
            ys.append(d * np.sin(b))
        if ranges is not None:
            full = np.asarray(ranges, dtype=np.float64)
            u = self._tangents(len(full))
            # The nearest camera return in each block of column_stride columns (an IR override,
            # below depth_min, does not count), at the block's centre bearing.
            z = np.minimum.reduceat(np.where(full >= depth_min, full, np.inf), self._starts)
            near = z < self.cfg.depth_near
            if near.any():
                zn = z[near]
                xs.append(self.cfg.camera_forward + zn)
                ys.append(zn * u[near])
        if xs:
            self._keep(np.concatenate(xs), np.concatenate(ys))

    def _tangents(self, columns: int) -> np.ndarray:
        """tan of each kept column's bearing (left positive), for `columns` columns."""
        if self._tan_for != columns:
            half = math.tan(math.radians(self.cfg.camera_hfov_deg) / 2.0)
            self._starts = np.arange(0, columns, self.cfg.column_stride)
            ends = np.minimum(self._starts + self.cfg.column_stride, columns)
            centres = 0.5 * (self._starts + ends) / columns
            self._tan = half * (1.0 - 2.0 * centres)
            self._tan_for = columns
        return self._tan

    def move(self, linear_m: float, angular_rad: float, dt: float) -> None:
        """The robot drove `linear_m` forward and turned `angular_rad` (left positive) in `dt` s:
        the kept points move the other way, and age; those older than memory_s go."""
        if not len(self._x):
            return
        half = 0.5 * angular_rad                     # the chord of the arc points along the mid heading
        x = self._x - linear_m * math.cos(half)
        y = self._y - linear_m * math.sin(half)
        c, s = math.cos(-angular_rad), math.sin(-angular_rad)
        x, y, age = c * x - s * y, s * x + c * y, self._age + dt
        if age[0] > self.cfg.memory_s:               # oldest first: drop a prefix
            keep = age <= self.cfg.memory_s
            x, y, age = x[keep], y[keep], age[keep]
        self._x, self._y, self._age = x, y, age

    def blocking_turn(self) -> int | None:
        """The turn away from the nearest kept point in a forward step's swept path, or None."""
        if not len(self._x):
            return None
        x, y = self._x, self._y
        reach = self.cfg.robot_radius + self.cfg.margin
        inside = (x > 0.0) & (np.abs(y) < reach)
        if not inside.any():
            return None
        yi = y[inside]
        gap = x[inside] - np.sqrt(np.maximum(reach * reach - yi ** 2, 0.0))   # to the body's front edge
        k = int(np.argmin(gap))
        if not gap[k] < self.cfg.ahead:
            return None
        return RIGHT if yi[k] > 0.0 else LEFT
