"""The send-home event (`mmqn hil --send-home-far METRES`) and the homing figures of the summary.

The event is a load spike: the first time the ground-truth robot is outside the dock's room and
at least METRES of free path from the docked pose, the simulated pack drops to a fraction just
under the controller's battery_low, and the battery model runs on from there. The controller,
which knows nothing of it, sees a low battery far from home and must find its way back: the
far docking trials (`mmqn dock-trials --start far`) measure that.

Rooms and paths are hil_sim/world/paths.py's, for the robot's radius and PATH_MARGIN_M. A map
whose free space is one room (a dead_ends maze, an open corridor map) has no room to leave:
there the distance alone decides, and the summary says so (`one_room_map`).

Also here, the other end of a run that is not --duration: `charge_cycles`, which
`--stop-after-cycles N` ends a run on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from controller.core.config import ControllerConfig
from hil_sim.world.battery import BatteryState
from hil_sim.world.config import BatteryConfig, ConfigError
from hil_sim.world.dock_site import docked_pose
from hil_sim.world.grid import GridMap
from hil_sim.world.paths import PATH_MARGIN_M, FreeSpace, Rooms, path_length
from hil_sim.world.physics import World

BATTERY_MARGIN = 0.02   # the pack is set this far under the controller's default battery_low


def default_battery() -> float:
    return round(ControllerConfig().battery_low - BATTERY_MARGIN, 6)


@dataclass(frozen=True)
class SendHomeConfig:
    far_m: float                                           # metres of free path from the docked pose
    battery: float = field(default_factory=default_battery)   # the fraction the pack is set to
    stop_after: bool = False   # end the run at CHARGING or HUMAN_ASSIST after the event

    def __post_init__(self) -> None:
        if not (isinstance(self.far_m, (int, float)) and math.isfinite(self.far_m) and self.far_m > 0):
            raise ConfigError(f"SendHomeConfig.far_m = {self.far_m!r}: expected a finite number of metres > 0")
        if not (isinstance(self.battery, (int, float)) and 0.0 < self.battery < 1.0):
            raise ConfigError(f"SendHomeConfig.battery = {self.battery!r}: expected a fraction in (0, 1)")


@dataclass(frozen=True)
class SentHome:
    """When and where the event fired, and how far home was then."""

    t: float                            # sim s since the run began
    pose: tuple[float, float, float]    # ground truth
    shortest_path_m: float              # free path to the docked pose
    rooms_away: int                     # doorways on that path
    outside_dock_room: bool             # False only on a one-room map


class SendHomeTrigger:
    """Watches the ground-truth pose; `check` returns the event the first time it fires."""

    def __init__(self, grid: GridMap, robot_radius: float, config: SendHomeConfig) -> None:
        self.config = config
        self.space = FreeSpace(grid, robot_radius + PATH_MARGIN_M)
        self.rooms = Rooms(grid, self.space)
        home = docked_pose(grid.dock, robot_radius)
        self.home = self.space.paths_to(home[0], home[1])
        self.dock_room = self.rooms.room(home[0], home[1])
        self.one_room = len(self.rooms.reachable_rooms(self.home)) <= 1
        self.event: SentHome | None = None

    def check(self, pose: tuple[float, float, float], t: float) -> SentHome | None:
        if self.event is not None:
            return None
        x, y, _ = pose
        outside = self.rooms.room(x, y) not in (self.dock_room, 0)
        if not (outside or self.one_room):
            return None
        distance = self.home.distance(x, y)
        if not (math.isfinite(distance) and distance >= self.config.far_m):
            return None
        doorways = self.rooms.doorways(self.home.path(x, y))
        self.event = SentHome(t, tuple(float(v) for v in pose), distance, doorways, outside)
        return self.event

    def observe(self, world: World, pose: tuple[float, float, float], t: float) -> None:
        """`check` the pose; when the event fires, the world's pack drops to the fraction."""
        if self.check(pose, t) is not None:
            world.set_battery(drained(world.battery, world.config.battery, self.config.battery))

    def ends_run(self, transitions: Sequence[dict[str, Any]]) -> bool:
        """--stop-after-homing: the trip home is over (`homing_over`), so the run may end."""
        return self.config.stop_after and homing_over(self.event, transitions)


def drained(state: BatteryState, cfg: BatteryConfig, fraction: float) -> BatteryState:
    """The pack at `fraction` of its capacity, the rest of its state as it was."""
    return replace(state, energy_wh=cfg.capacity_wh * fraction)


def _first(transitions: Sequence[dict[str, Any]], mode: str, after: float) -> dict[str, Any] | None:
    return next((tr for tr in sorted(transitions, key=lambda tr: tr["t"])
                 if tr["to"] == mode and tr["t"] >= after - 1e-9), None)


def homing_over(event: SentHome | None, transitions: Sequence[dict[str, Any]]) -> bool:
    """The trip home has ended: CHARGING or HUMAN_ASSIST since the event."""
    return event is not None and any(_first(transitions, m, event.t) for m in ("CHARGING", "HUMAN_ASSIST"))


def charge_cycles(transitions: Sequence[dict[str, Any]]) -> int:
    """The charge cycles the controller made: each LOW_BATTERY followed, through a charge, by
    UNDOCKING -> EXPLORING (a docked start's first undocking is not one)."""
    cycles, low = 0, False
    for tr in sorted(transitions, key=lambda tr: tr["t"]):
        if tr["to"] == "LOW_BATTERY":
            low = True
        elif low and tr["from"] == "UNDOCKING" and tr["to"] == "EXPLORING":
            cycles, low = cycles + 1, False
    return cycles


def homing_summary(trigger: SendHomeTrigger, times: Sequence[float], trajectory: Sequence[tuple[float, float, float]],
                   transitions: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary's `homing`: the event, the shortest free path home then, the ground-truth
    metres driven from it to CHARGING (or the end), the times to DOCKING and CHARGING, the
    driven/shortest ratio. Times are sim s since the run began."""
    cfg, event = trigger.config, trigger.event
    out: dict[str, Any] = {"far_m": cfg.far_m, "battery_set": cfg.battery, "one_room_map": trigger.one_room,
                           "sent_home": event is not None}
    if event is None:
        return out
    docking, charging = _first(transitions, "DOCKING", event.t), _first(transitions, "CHARGING", event.t)
    assist = _first(transitions, "HUMAN_ASSIST", event.t)
    end = charging["t"] if charging is not None else math.inf
    t = np.asarray(times, dtype=float)
    xy = np.asarray([p[:2] for p in trajectory], dtype=float).reshape(-1, 2)
    driven = path_length(xy[(t >= event.t - 1e-9) & (t <= end + 1e-9)])

    def since(tr: dict[str, Any] | None) -> float | None:
        return None if tr is None else round(tr["t"] - event.t, 3)

    return {**out, "sent_home_at_s": round(event.t, 3), "sent_home_pose": [round(v, 3) for v in event.pose],
            "outside_dock_room": event.outside_dock_room, "rooms_away": event.rooms_away,
            "shortest_path_m": round(event.shortest_path_m, 3), "driven_m": round(driven, 3),
            "seek_s": {"docking": since(docking), "charging": since(charging)},
            "path_ratio": round(driven / event.shortest_path_m, 3),
            "charging_battery": None if charging is None else charging.get("battery"),
            "human_assist_at_s": since(assist)}
