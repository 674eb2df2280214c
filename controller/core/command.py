"""What one control step returns (Command), hands to online learning (StepSample) and asks
of the wheels (Drive): the controller core's value types (controller/core/controller.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller.mission.modes import Event, Mode, Transition


@dataclass(frozen=True)
class Command:
    linear: float                 # m/s, always finite
    angular: float                # rad/s, REP 103, always finite
    mode: Mode
    action: int | None            # the discrete action driven, None when not the policy's
    reason: str                   # why this command ("policy", "shield: obstacle ahead", "depth stale", ...)
    vetoed: bool = False
    q_values: np.ndarray | None = None
    transition: Transition | None = None
    events: tuple[Event, ...] = ()
    collision: bool = False       # a bumper contact began this step

    @property
    def is_stop(self) -> bool:
        return self.linear == 0.0 and self.angular == 0.0


class StepSample(NamedTuple):
    """What online learning needs from one step (controller/learning/runtime.py): no copies, no work.

    `frame` is the perception vector pushed onto the memory stack (metres), None on a fault
    step (nothing pushed). `depth`/`ir` are the raw latest readings the env's reward is
    computed from (the unfiltered fused minimum, as hil_sim/world/env.py does). `contact` is a
    fresh bumper press now: the collision term of the reward. With a place input
    (controller/core/place_feed.py), `place` is the crop the network was fed after the stack
    (zeros without odometry) and `visit_weight` the visited cell's weight before this step's
    visit, the visit reward's input (None: no visit); both None for a frames-only model."""
    frame: np.ndarray | None
    action: int | None            # the action driven (after turn commitment and the shield)
    depth: np.ndarray | None
    ir: np.ndarray | None
    contact: bool
    collision: bool               # a contact began this step (counted once)
    vetoed: bool
    learning: bool                # Controller.learning after this step's mode events
    place: np.ndarray | None = None
    visit_weight: float | None = None


class Drive(NamedTuple):
    """What the mode asks the wheels for this step; step() wraps it in the Command."""
    linear: float
    angular: float
    action: int | None
    reason: str
    vetoed: bool = False
    collision: bool = False

