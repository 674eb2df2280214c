"""The filtered perception, shared by the robot's controller and training (docs/design.md §2).

Depth frames and IR readings go in with the time they were measured; the perception
vector of the paper comes out: band minimum -> column Kalman filter, IR Kalman filter,
then the IR override. One object per robot (or per training env), so both see exactly
the same observations.
"""

from __future__ import annotations

import math

import numpy as np

from controller.perception.fusion import (
    Perception,
    PerceptionConfig,
    band_minimum,
    override_with_ir,
)
from controller.perception.kalman import (
    ColumnEstimate,
    ColumnFilter,
    ColumnFilterConfig,
    RangeFilter,
    RangeFilterConfig,
)
from controller.state_keys import under_prefix, with_prefix


class Perceiver:
    def __init__(self, perception: PerceptionConfig, columns: ColumnFilterConfig, ranges: RangeFilterConfig,
                 period_s: float) -> None:
        self.config = perception
        self.period_s = period_s        # the dt used for a first reading, or when stamps do not advance
        self.columns = ColumnFilter(columns)
        self.ranges = RangeFilter(ranges)
        self.reset()

    def reset(self) -> None:
        self.columns.reset()
        self.ranges.reset()
        self._estimate: ColumnEstimate | None = None
        self._band = np.full(self.config.columns, np.nan, dtype=np.float32)   # the newest frame, unfiltered
        self._ir = np.full(3, np.nan, dtype=np.float32)
        self._ir_raw = np.full(3, np.nan, dtype=np.float64)   # the newest reading, unfiltered
        self._depth_stamp = -math.inf
        self._ir_stamp = -math.inf

    @property
    def ready(self) -> bool:
        return self._estimate is not None

    @property
    def ir(self) -> np.ndarray:
        """The filtered IR ranges, REP 117 (NaN before any reading)."""
        return self._ir

    def update_depth(self, image: np.ndarray, stamp: float) -> None:
        """A depth frame in metres (NaN/0/Inf = no return) or uint16 millimetres."""
        dt = self._dt(stamp - self._depth_stamp)
        self._depth_stamp = stamp
        self._band = band_minimum(image, self.config)
        self._estimate = self.columns.update(self._band, dt)

    def update_ir(self, ranges: np.ndarray, stamp: float) -> None:
        """Three REP 117 ranges: left, centre, right."""
        dt = self._dt(stamp - self._ir_stamp)
        self._ir_stamp = stamp
        self._ir_raw = np.asarray(ranges, dtype=np.float64)
        self._ir = self.ranges.update(self._ir_raw, dt)

    def depth_return(self, c0: int, c1: int) -> bool:
        """Whether the newest depth frame has any valid return in columns c0:c1. The filter
        holds a column through no-returns (kalman.py), which is right for a pixel that lost
        its return but not for a camera that returns nothing at all (a NaN or Inf flood):
        the shield asks this too."""
        return not bool(np.isnan(self._band[c0:c1]).all())

    def ir_return(self, i: int) -> bool:
        """Whether the newest reading of IR sensor i is a finite return. The IR filter holds an
        estimate through invalid readings for about a second (kalman.py); in a NaN or +Inf flood
        that estimate is not a measurement of now, and the shield asks this too."""
        return bool(math.isfinite(self._ir_raw[i]))

    def perception(self) -> Perception:
        """Filtered columns (unknown ones at max_range) with the filtered IR override."""
        if self._estimate is None:
            raise RuntimeError("no depth frame yet: call update_depth first")
        return override_with_ir(self._estimate.ranges.copy(), self._estimate.unknown.copy(), self._ir, self.config)

    def _dt(self, dt: float) -> float:
        return dt if math.isfinite(dt) and dt > 0.0 else self.period_s

    def get_state(self) -> dict[str, np.ndarray]:
        state = with_prefix("columns.", self.columns.get_state())
        state.update(with_prefix("ranges.", self.ranges.get_state()))
        state["ir"] = self._ir.copy()
        state["band"] = self._band.copy()
        state["stamps"] = np.array([self._depth_stamp, self._ir_stamp])
        if self._estimate is not None:
            state["estimate.ranges"] = self._estimate.ranges.copy()
            state["estimate.unknown"] = self._estimate.unknown.copy()
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self.columns.set_state(under_prefix(state, "columns."))
        self.ranges.set_state(under_prefix(state, "ranges."))
        self._ir = np.asarray(state["ir"], dtype=np.float32).copy()
        if "band" in state:
            self._band = np.asarray(state["band"], dtype=np.float32).copy()
        self._depth_stamp, self._ir_stamp = (float(v) for v in state["stamps"])
        if "estimate.ranges" in state:
            n = len(state["estimate.ranges"])
            self._estimate = ColumnEstimate(np.asarray(state["estimate.ranges"], dtype=np.float32).copy(),
                                            np.zeros(n), np.asarray(state["estimate.unknown"], dtype=bool).copy(),
                                            np.zeros(n, dtype=bool))
        else:
            self._estimate = None
