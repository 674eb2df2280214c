"""What the controller is given each step, and how it accepts or refuses each reading.

Every reading carries the time it was measured. The controller keeps, per sensor, the
newest accepted one; a reading older than that (out of order), one stamped in the
future (a clock fault), or one that fails validation is refused with a reason and
never reaches the filters. Nothing here raises on bad data: refusing is the answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np


@dataclass(frozen=True)
class DepthReading:
    image: np.ndarray     # float metres (NaN/0/Inf = no return) or uint16 millimetres (0 = no return)
    stamp: float


@dataclass(frozen=True)
class RangeReading:
    ranges: np.ndarray    # (3,) left, centre, right; REP 117 (-Inf too close, +Inf clear, NaN invalid)
    stamp: float


@dataclass(frozen=True)
class BatteryReading:
    percentage: float     # fraction 0-1 (sensor_msgs/BatteryState); NaN = unknown
    charging: bool        # power_supply_status CHARGING or FULL
    current: float        # A, negative while discharging; NaN = unknown
    stamp: float


@dataclass(frozen=True)
class DockReading:
    x: float              # dock pose in the robot frame: forward, left, yaw
    y: float
    yaw: float
    stamp: float


@dataclass(frozen=True)
class BumperReading:
    pressed: bool
    stamp: float


@dataclass(frozen=True)
class Readings:
    """The latest message of each topic (None: none received yet)."""

    depth: DepthReading | None = None
    ir: RangeReading | None = None
    battery: BatteryReading | None = None
    dock: DockReading | None = None
    bumper: BumperReading | None = None


R = TypeVar("R")


class Track(Generic[R]):
    """The newest accepted reading of one sensor and why the last one was refused."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.latest: R | None = None
        self.stamp = -math.inf
        self.refused = ""

    def offer(self, reading: R | None, now: float, future_tolerance: float, problem: str | None) -> bool:
        """Accept `reading` if it is new, in order, not from the future and valid; True if accepted."""
        if reading is None:
            return False
        stamp = float(reading.stamp)  # type: ignore[attr-defined]
        if stamp == self.stamp:
            return False  # the same message again: not new data
        if not math.isfinite(stamp):
            self.refused = f"{self.name}: non-finite stamp"
        elif stamp > now + future_tolerance:
            self.refused = f"{self.name}: stamp {stamp - now:.3f} s in the future"
        elif stamp < self.stamp:
            self.refused = f"{self.name}: out of order ({self.stamp - stamp:.3f} s older than the last)"
        elif problem is not None:
            self.refused = f"{self.name}: {problem}"
        else:
            self.latest, self.stamp, self.refused = reading, stamp, ""
            return True
        return False

    def age(self, now: float) -> float:
        return now - self.stamp

    def fresh(self, now: float, timeout: float) -> bool:
        return self.latest is not None and self.age(now) <= timeout


def depth_problem(reading: DepthReading, columns: int, rows: int) -> str | None:
    image = reading.image
    if not isinstance(image, np.ndarray) or image.ndim != 2:
        return f"expected a 2-D image, found {type(image).__name__} of shape {getattr(image, 'shape', None)}"
    if image.dtype.kind not in "fu":
        return f"expected float32 metres or uint16 millimetres, found dtype {image.dtype}"
    if image.shape[0] < rows or image.shape[1] < columns:
        return f"expected at least {columns} x {rows} pixels, found {image.shape[1]} x {image.shape[0]}"
    return None


def range_problem(reading: RangeReading) -> str | None:
    ranges = np.asarray(reading.ranges)
    if ranges.shape != (3,) or ranges.dtype.kind != "f":
        return f"expected 3 float ranges, found shape {ranges.shape} dtype {ranges.dtype}"
    negative = [r for r in ranges.tolist() if r < 0.0 and r != -math.inf]  # -Inf is REP 117's "too close"
    if negative:
        return f"negative range {min(negative):.3f} m"
    return None


def battery_problem(reading: BatteryReading) -> str | None:
    p = reading.percentage
    if math.isfinite(p) and not 0.0 <= p <= 1.0:
        return f"percentage {p!r}: expected a fraction in [0, 1] (NaN = unknown)"
    return None


def dock_problem(reading: DockReading) -> str | None:
    if not all(math.isfinite(v) for v in (reading.x, reading.y, reading.yaw)):
        return "non-finite dock pose"
    return None
