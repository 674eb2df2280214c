"""What the IR rangers and the camera saw close by, remembered after it leaves their view.

The camera (±29°, and only from 0.5 m) and the IR beams (0°, ±30°) see nothing beside the
robot. A wall corner that a side beam saw within a few centimetres of the rim, or that the
camera saw on its way past, is still there after a turn or a few steps have taken it out of
view, and a forward step then clips it: the grazes the shield alone let through
(models/REPORT.md). NearField keeps those returns as points in the robot frame for a few
seconds, carries them along by the motion the controller commanded (no odometry is
subscribed, docs/design.md §3; over a few seconds dead reckoning from the commands is close enough),
and says when one of them lies in the path a forward step would sweep.

It keeps bumper contacts too (touch(), controller/safety/contact.py picks where on the rim):
an edge that no sensor sees is known only from having been hit, and a contact kept as points
on the rim is carried with the motion like a return, for contact_memory_s, and vetoes forward
into that place until the robot has turned clear of it.

Pure numpy; the controller core and the evaluation share it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.actions import LEFT, RIGHT
from controller.safety.contact import ContactArc, touched_arc

RETURN_REASON = "obstacle beside (near-field memory)"
CONTACT_REASON = "a contact there (bumper memory)"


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
    # Bumper contacts (touch()): kept this long (0: off), within contact_range of the centre; a
    # forward step is vetoed while one lies in the swept path within contact_ahead of the body.
    contact_memory_s: float
    contact_ahead: float
    contact_range: float
    contact_arc_deg: float                # where on the rim: controller/safety/contact.py
    contact_touch_range: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.memory_s) and self.memory_s >= 0):
            raise ValueError(f"NearFieldConfig.memory_s = {self.memory_s!r}: expected seconds >= 0 (0: off)")
        if not (math.isfinite(self.contact_memory_s) and self.contact_memory_s >= 0):
            raise ValueError(f"NearFieldConfig.contact_memory_s = {self.contact_memory_s!r}: "
                             "expected seconds >= 0 (0: off)")
        if not (math.isfinite(self.contact_arc_deg) and 0.0 <= self.contact_arc_deg <= 90.0):
            raise ValueError(f"NearFieldConfig.contact_arc_deg = {self.contact_arc_deg!r}: expected degrees in [0, 90]")
        for name in ("robot_radius", "min_range", "near_range", "ahead", "depth_near", "contact_ahead",
                     "contact_range", "contact_touch_range"):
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
        self._cx = self._cy = self._cage = np.empty(0)     # bumper contacts, oldest first
        self._cturn = np.empty(0, dtype=np.int64)           # the turn that clears each one

    _STATE = ("x", "y", "age", "cx", "cy", "cage", "cturn")

    def get_state(self) -> dict[str, np.ndarray]:
        """The kept returns and contacts, for a checkpoint (Controller.get_state)."""
        return {name: getattr(self, "_" + name).copy() for name in self._STATE}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """What get_state() gave; checked whole before anything changes."""
        arrays = {name: np.asarray(state[name]) for name in self._STATE}
        if len({len(arrays[n]) for n in ("x", "y", "age")}) != 1 or \
                len({len(arrays[n]) for n in ("cx", "cy", "cage", "cturn")}) != 1:
            raise ValueError("near-field state: expected arrays of one length per point set")
        for name, value in arrays.items():
            setattr(self, "_" + name, value.astype(np.int64 if name == "cturn" else np.float64).ravel())

    @property
    def contacts(self) -> np.ndarray:
        """[N, 3]: the kept contact points, x, y in metres, age in seconds (a copy)."""
        return np.column_stack([self._cx, self._cy, self._cage])

    def bumped(self, linear: float, angular: float, ir: np.ndarray, ranges: np.ndarray | None,
               sections: tuple[tuple[int, int], tuple[int, int]]) -> ContactArc:
        """The bumper fired while driving (`linear`, `angular`): keep the arc of the rim it most likely
        touched (controller/safety/contact.py, from the kept returns, `ir` and the camera's side
        `sections` of `ranges`). The controller core and the evaluation both call this."""
        arc = touched_arc(linear, angular, self.points, ir, ranges, sections, self.cfg.robot_radius,
                          self.cfg.contact_touch_range, math.radians(self.cfg.contact_arc_deg))
        self.touch(arc.bearings, arc.turn)
        return arc

    def touch(self, bearings: np.ndarray, turn: int) -> None:
        """Keep a bumper contact: points on the rim at `bearings` (radians, robot frame), and the
        turn in place (LEFT or RIGHT) that clears them."""
        if self.cfg.contact_memory_s == 0.0:
            return
        b = np.asarray(bearings, dtype=np.float64).ravel()
        r = self.cfg.robot_radius
        self._cx = np.concatenate([self._cx, r * np.cos(b)])
        self._cy = np.concatenate([self._cy, r * np.sin(b)])
        self._cage = np.concatenate([self._cage, np.zeros(len(b))])
        self._cturn = np.concatenate([self._cturn, np.full(len(b), int(turn), dtype=np.int64)])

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
        the kept points move the other way, and age; returns older than memory_s go, and
        contacts older than contact_memory_s or further than contact_range."""
        if len(self._x):
            x, y = _carried(self._x, self._y, linear_m, angular_rad)
            age = self._age + dt
            if age[0] > self.cfg.memory_s:           # oldest first: drop a prefix
                keep = age <= self.cfg.memory_s
                x, y, age = x[keep], y[keep], age[keep]
            self._x, self._y, self._age = x, y, age
        if len(self._cx):
            x, y = _carried(self._cx, self._cy, linear_m, angular_rad)
            age = self._cage + dt
            keep = (age <= self.cfg.contact_memory_s) & (x * x + y * y <= self.cfg.contact_range ** 2)
            self._cx, self._cy, self._cage, self._cturn = x[keep], y[keep], age[keep], self._cturn[keep]

    def blocking(self) -> tuple[int, str] | None:
        """(turn, why) when a forward step's swept path holds a kept contact (the turn that clears
        the newest one) or else a kept return (the turn away from the nearest); None when clear."""
        reach = self.cfg.robot_radius + self.cfg.margin
        if len(self._cx):
            blocking = np.flatnonzero(_gap_ahead(self._cx, self._cy, reach) < self.cfg.contact_ahead)
            if len(blocking):
                return int(self._cturn[blocking[-1]]), CONTACT_REASON
        if not len(self._x):
            return None
        gap = _gap_ahead(self._x, self._y, reach)
        k = int(np.argmin(gap))
        if not gap[k] < self.cfg.ahead:
            return None
        return (RIGHT if self._y[k] > 0.0 else LEFT), RETURN_REASON


def _carried(x: np.ndarray, y: np.ndarray, linear_m: float, angular_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame points after the robot drove `linear_m` along the chord and turned `angular_rad`."""
    half = 0.5 * angular_rad                         # the chord of the arc points along the mid heading
    x = x - linear_m * math.cos(half)
    y = y - linear_m * math.sin(half)
    c, s = math.cos(-angular_rad), math.sin(-angular_rad)
    return c * x - s * y, s * x + c * y


def _gap_ahead(x: np.ndarray, y: np.ndarray, reach: float) -> np.ndarray:
    """Forward travel before the body (widened to `reach`) meets each point; inf for points
    outside the swept corridor or behind."""
    inside = (x > 0.0) & (np.abs(y) < reach)
    gap = np.full(len(x), np.inf)
    gap[inside] = x[inside] - np.sqrt(np.maximum(reach * reach - y[inside] ** 2, 0.0))   # to the front edge
    return gap
