"""The place input in the control step (issue 16): where the robot has been, fed after the stack.

A model that declares a place input (`mmqn.place_input`, controller/policy/place_input.py) is
fed, after its scaled perception stack, a crop of the visit memory (controller/navigation/visits.py)
around the robot. `PlaceFeed` owns that memory and the odometer it fades with, and
`Controller.step` asks it for the crop once per step that runs the network (every step without
a sensor fault, whatever the mode: the Q-values are computed before the mode steps), in this
order:

1. the step's readings are accepted (the odometry offered to PlaceKeeper's OdomTracker) and
   the last command's motion carried (the tracker's freeze check);
2. `step` asks PlaceKeeper.locate(now) for this step's pose: the tracker's silence check, then
   its fresh pose (None: none fresh, or frozen). PlaceKeeper.update, after inference, makes the
   same check (a second call in one step changes nothing) and finds the same pose;
3. a break of the odom frame since the last step (the tracker's `breaks` moved: a reset, an
   adopted jump, a silence, a freeze) resets the visit memory, since the remembered cells no
   longer join up with the frame; the odometer skips the jump;
4. with a pose: the odometer adds the distance from the last pose fed, then VisitMemory.step
   (visit, then crop, at the same pose), as training's ObservationPipeline does;
   without one: zeros, no visit, and `state` says so (diagnostics; the node warns once a spell).

The memory is kept in checkpoints: exactly on a resume, and on a real restart too, as the trail
home is: a power cut does not move the robot. Whether it still holds is checked against the
first pose after the restart (it must continue within RESTART_MATCH_M of the last pose fed, not
start again at the origin) and against the clock (not behind the last step's); else it is
forgotten, with the reason in diagnostics.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.core.place import RESTART_MATCH_M, PlaceKeeper
from controller.navigation.odometry import Pose
from controller.navigation.visits import VisitConfig, VisitMemory
from controller.policy.place_input import PlaceInput
from controller.state_keys import under_prefix, with_prefix

ORIGIN_M = 1e-3      # a pose this near the origin after a restart: the base driver restarted too


def _at_origin(pose: Pose) -> bool:
    return abs(pose.x) < ORIGIN_M and abs(pose.y) < ORIGIN_M


class PlaceFeed:
    def __init__(self, place: PlaceInput) -> None:
        self.place = place
        self.visits = VisitMemory(VisitConfig.from_place_input(place))
        self._zeros = np.zeros(place.width, dtype=np.float32)
        self._zeros.setflags(write=False)
        self.crop: np.ndarray = self._zeros   # this step's place input (a new array each fed step)
        self.weight: float | None = None      # the visited cell's weight before this step's visit; None: no visit
        self.driven_m = 0.0                   # the odometer: metres between consecutive poses fed
        self.state = "not started"
        self.resets = 0                       # visit memory resets (odometry breaks, a failed restart check)
        self.why = ""                         # the last reset's reason
        self.spells = 0                       # times the feed went to zeros (the node warns once each)
        self._last: Pose | None = None        # the last pose fed, for the odometer (None after a break)
        self._last_now = -math.inf            # the last step fed a pose
        self._breaks = 0                      # the tracker's break count the memory was kept under
        self._verify = False                  # restored after a real restart: check the first pose

    def step(self, place: PlaceKeeper, now: float) -> np.ndarray:
        """This step's place input, (cells * cells,) float32 in [0, 1); zeros without a fresh pose."""
        pose = place.locate(now)
        if place.odom.breaks != self._breaks:
            self._breaks = place.odom.breaks
            self._forget(f"odometry break: {place.odom.last_break or place.odom.state}")
        if pose is None:
            return self._no_input(f"no odometry ({place.odom.state}): zeros")
        if self._verify:
            self._check_restart(pose, now)
        try:
            driven = self.driven_m + (0.0 if self._last is None else
                                      math.hypot(pose.x - self._last.x, pose.y - self._last.y))
            weight, crop = self.visits.step(pose, now, driven)
        except ValueError as error:   # odometry beyond 1000 km, a non-finite clock: a fault, not a place
            self._last = None
            return self._no_input(f"pose refused ({error}): zeros")
        self.driven_m, self._last, self._last_now = driven, pose, now
        self.weight, self.crop, self.state = weight, crop, "fed"
        return crop

    def _no_input(self, state: str) -> np.ndarray:
        if not self.state.endswith("zeros"):
            self.spells += 1
        self.weight, self.crop, self.state = None, self._zeros, state
        return self._zeros

    def _forget(self, why: str) -> None:
        self.visits.reset()
        self._last = None
        self.resets += 1
        self.why = why

    def _check_restart(self, pose: Pose, now: float) -> None:
        self._verify = False
        last = self._last
        if now < self._last_now:
            self._forget(f"after the restart the clock ({now:.1f} s) is behind the checkpoint's "
                         f"({self._last_now:.1f} s)")
        elif last is not None:
            moved = math.hypot(pose.x - last.x, pose.y - last.y)
            if moved > RESTART_MATCH_M or (_at_origin(pose) and not _at_origin(last)):
                self._forget(f"after the restart odometry is {moved:.1f} m from where the visits were kept "
                             "(the base driver restarted too?)")

    def diagnostics(self) -> dict[str, Any]:
        return {"place_input": {"kind": self.place.describe(), "state": self.state,
                                "warn": "" if self.state == "fed" else self.state, "resets": self.resets,
                                "last_reset": self.why, "driven_m": round(self.driven_m, 2)}}

    # -- checkpoint state -------------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = with_prefix("visits.", self.visits.get_state())
        arrays["odometer"] = np.array([self.driven_m, self._last_now], dtype=np.float64)
        arrays["last_pose"] = np.array([] if self._last is None else list(self._last), dtype=np.float64)
        return arrays, {"breaks": self._breaks, "resets": self.resets, "why": self.why, "state": self.state,
                        "spells": self.spells, "weight": self.weight}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any], exact: bool, breaks: int) -> None:
        """Checked whole before anything changes (ValueError). exact: everything; else (a real
        restart) the memory and odometer, kept under the new tracker's `breaks`, checked at the
        first pose. The crop of the last step is not kept: the next step makes its own."""
        visits = VisitMemory(self.visits.config)
        visits.set_state(under_prefix(arrays, "visits."))
        odometer = np.asarray(arrays["odometer"], dtype=np.float64).ravel()
        last = np.asarray(arrays["last_pose"], dtype=np.float64).ravel()
        if odometer.shape != (2,) or not (math.isfinite(odometer[0]) and odometer[0] >= 0.0) \
                or math.isnan(odometer[1]) or odometer[1] == math.inf:
            raise ValueError(f"place input state: odometer: expected [metres >= 0, last time], "
                             f"found {odometer.tolist()}")
        if len(last) not in (0, 3) or not np.all(np.isfinite(last)):
            raise ValueError(f"place input state: last_pose: expected [] or finite [x, y, yaw], found {last.tolist()}")
        counts = [int(meta[k]) for k in ("breaks", "resets", "spells")]
        weight = None if meta["weight"] is None else float(meta["weight"])
        why, state = str(meta["why"]), str(meta["state"])
        self.visits, self.driven_m, self._last_now = visits, float(odometer[0]), float(odometer[1])
        self._last = Pose(*(float(v) for v in last)) if len(last) else None
        saved_breaks, self.resets, self.spells = counts
        self.why = why
        if exact:
            self._breaks, self.state, self.weight, self._verify = saved_breaks, state, weight, False
        else:
            self._breaks, self.state, self.weight, self._verify = breaks, "restored: not started", None, True
