"""The safety shield (docs/design.md §4), independent of the learned policy.

It never lets the robot drive forward into something close or unknown ahead; it
turns toward the freer side instead, and counts every veto.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.actions import FORWARD, LEFT, RIGHT


@dataclass(frozen=True)
class ShieldConfig:
    """No defaults: controller.core.config.ControllerConfig builds this with shield_config()
    (the columns are its perception's IR sections)."""
    stop_distance: float                 # safety_stop_distance, metres, from the rim (IR) or camera
    ahead_columns: tuple[int, int]       # the centre IR sensor's section
    left_columns: tuple[int, int]
    right_columns: tuple[int, int]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.stop_distance) and 0.0 < self.stop_distance < 5.0):
            raise ValueError(f"safety_stop_distance = {self.stop_distance!r}: expected metres in (0, 5)")


@dataclass(frozen=True)
class ShieldDecision:
    action: int
    vetoed: bool
    reason: str


def ahead_blocked(ranges: np.ndarray, unknown: np.ndarray, ir_centre: float, ir_centre_valid: bool,
                  cfg: ShieldConfig, depth_return: bool = True, ir_return: bool = True) -> str | None:
    """Why forward is unsafe, or None. REP 117 for the IR: -Inf too close, +Inf clear, NaN invalid.

    `depth_return`: the newest depth frame has some valid return ahead. When it has none and
    the centre IR has no finite return either (NaN, or +Inf), nothing measured now says the
    way is free, whatever the filters still hold: no forward. A real scene ahead nearly
    always returns something within 5 m (a corridor's walls at the edge of the section); a
    blind camera with a blind IR is a fault or a flood. `ir_return`: the newest centre IR
    reading itself is a finite return (the filtered value holds through a flood's first second).
    """
    c0, c1 = cfg.ahead_columns
    if float(ranges[c0:c1].min()) < cfg.stop_distance:   # methods: cheaper calls than np.min
        return "obstacle ahead"
    if ir_centre_valid and (ir_centre == -np.inf or ir_centre < cfg.stop_distance):
        return "obstacle ahead (IR)"
    if not depth_return and not (ir_return and ir_centre_valid and math.isfinite(ir_centre)):
        return "ahead unmeasured: no depth return in this frame and no IR return"
    if not ir_centre_valid and bool(unknown[c0:c1].all()):
        return "ahead unknown: no depth return and no valid IR"
    return None


def freer_turn(ranges: np.ndarray, cfg: ShieldConfig) -> int:
    """Turn toward the side with more room (column 0 is the robot's left)."""
    (l0, l1), (r0, r1) = cfg.left_columns, cfg.right_columns
    return LEFT if float(ranges[l0:l1].min()) >= float(ranges[r0:r1].min()) else RIGHT


def shield(action: int, ranges: np.ndarray, unknown: np.ndarray, ir_centre: float, ir_centre_valid: bool,
           cfg: ShieldConfig, depth_return: bool = True, beside: tuple[int, str] | None = None,
           ir_return: bool = True) -> ShieldDecision:
    """`beside`: controller.safety.near_field's (turn, why) away from something remembered in the
    path that no sensor sees now, a return or a bumper contact (None: nothing there)."""
    if action != FORWARD:
        return ShieldDecision(action, False, "")
    reason = ahead_blocked(ranges, unknown, ir_centre, ir_centre_valid, cfg, depth_return, ir_return)
    if reason is not None:
        return ShieldDecision(freer_turn(ranges, cfg), True, reason)
    if beside is not None:
        return ShieldDecision(beside[0], True, beside[1])
    return ShieldDecision(action, False, "")


def shield_perceived(action: int, perceiver: Any, perception: Any, cfg: ShieldConfig,
                     beside: tuple[int, str] | None = None) -> ShieldDecision:
    """shield() on what a controller.perception.perceiver.Perceiver holds now: `perception` (its fused
    ranges), the filtered centre IR, and whether the newest depth frame and the newest centre
    IR reading measured anything ahead. The controller core and the evaluation both call this."""
    ir_centre = float(perceiver.ir[1])
    return shield(action, perception.ranges, perception.unknown, ir_centre, not math.isnan(ir_centre), cfg,
                  perceiver.depth_return(*cfg.ahead_columns), beside, perceiver.ir_return(1))
