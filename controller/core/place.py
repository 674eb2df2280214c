"""The place memory in the control step: odometry in, the dock and the trail kept, the
charge home estimated, and SEEKING_DOCK's way home steered (controller/navigation/).

`Controller.step` calls this object at fixed points (accept, carry, update, transition,
steer); it holds no clock and no I/O, as the rest of the core.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.core.config import ControllerConfig
from controller.mission.modes import Mode, Transition
from controller.navigation import homing
from controller.navigation.energy import DrainEstimate
from controller.navigation.homing import HomingState, Phase, Steer
from controller.navigation.odometry import OdomTracker, Pose
from controller.navigation.place_memory import PlaceMemory
from controller.perception.fusion import Perception
from controller.perception.readings import DockReading, OdomReading

DRIVING = (Mode.EXPLORING, Mode.SEEKING_DOCK, Mode.UNDOCKING)   # drain per metre is measured here
RESTART_MATCH_M = 1.0   # after a restart, odometry must continue within this of the remembered trail


class PlaceKeeper:
    def __init__(self, config: ControllerConfig) -> None:
        self.configure(config)
        nav = config.navigation
        self.odom = OdomTracker(nav)
        self.memory = PlaceMemory(nav)
        self.drain = DrainEstimate(nav)
        self.homing: HomingState | None = None
        self.fallback = ""                    # why this seek explores instead of homing
        self._plan: homing.Plan | None = None   # the trail home, frozen while homing
        self._slopes: np.ndarray | None = None  # of the depth columns
        self._seen = homing.SeenPoints(config.navigation)   # close edges out of view, while homing
        self._clear_to_staging = False        # homing's last step cut straight to the staging point
        self._homing_anchors = 0              # the memory's anchors when homing began
        self._driven_m = 0.0
        self._last_pose: Pose | None = None
        self._verify = False                  # restored from a checkpoint: check odometry continues the trail
        self.pose: Pose | None = None         # this step's odometry pose (None: none fresh)

    def configure(self, config: ControllerConfig) -> None:
        self.config = config
        self.nav = config.navigation
        self.geo = homing.Geometry(
            robot_radius=config.robot_radius, staging_distance=config.dock_staging_distance,
            hfov_deg=config.near_field_camera_hfov_deg, camera_forward=config.near_field_camera_forward,
            angular_speed=config.angular_speed, scan_s=config.seek_scan_s)

    # -- each step --------------------------------------------------------------------------

    def accept(self, reading: OdomReading | None, now: float) -> None:
        self.odom.offer(reading, now, self.config.future_tolerance_s)

    def carry(self, linear: float, angular: float, dt: float) -> None:
        self.odom.commanded(linear * dt, angular * dt)

    def locate(self, now: float) -> Pose | None:
        """This step's fresh odometry pose, after the tracker's silence check (None: none fresh,
        or frozen). Idempotent within a step: the place input asks before inference
        (controller/core/place_feed.py), update() after, and both see the same pose."""
        timeout = self.config.sensor_timeout_s
        self.odom.check(now, timeout)
        return self.odom.pose(now, timeout)

    def update(self, now: float, mode: Mode, battery: float | None, charging: bool,
               detection: DockReading | None) -> None:
        pose = self.locate(now)
        if self.odom.breaks != self.memory.epoch and not self._verify:
            self.memory.forget(self.odom.last_break or "odometry frame changed")
        self.pose = pose
        if pose is None:
            return
        if self._verify:
            self._check_restart(pose)
        if self._last_pose is not None:
            self._driven_m += math.hypot(pose.x - self._last_pose.x, pose.y - self._last_pose.y)
        self._last_pose = pose
        self.drain.observe(battery if mode in DRIVING else None, charging, self._driven_m)
        if detection is not None:
            self.memory.saw_dock(pose, detection.x, detection.y, detection.yaw, self.config.robot_radius,
                                 self.odom.breaks)
            self.odom.acknowledge()
        if self.homing is not None and self._homing_anchors != self.memory.anchors:
            self.homing = None            # a new trail (re-anchored): homing's frozen copy no longer holds
        if not self._homing_active():
            self.memory.moved(pose, self.odom.breaks)

    def _check_restart(self, pose: Pose) -> None:
        """A controller restarted from a checkpoint: its memory holds if odometry continues the
        trail (the base driver kept running), not if it starts again at the origin."""
        self._verify = False
        trail = self.memory.trail()
        at_origin = abs(pose.x) < 1e-3 and abs(pose.y) < 1e-3
        if not self.memory.reliable or not len(trail):
            return
        nearest = float(np.min(np.hypot(trail[:, 0] - pose.x, trail[:, 1] - pose.y)))
        if at_origin or nearest > RESTART_MATCH_M:
            self.memory.forget(f"after the restart odometry is {nearest:.1f} m from the remembered trail "
                               "(the base driver restarted too?)")
        self.memory.epoch = self.odom.breaks

    def transition(self, t: Transition) -> None:
        if t.target is Mode.CHARGING and self.pose is not None and self.config.homing:
            self.memory.anchor(self.pose, self.odom.breaks)      # on the dock: it is here
            self.odom.acknowledge()
        if t.target not in (Mode.SEEKING_DOCK, Mode.SAFE_STOP):
            self.homing, self.fallback = None, ""
            self._seen.clear()

    def home_charge(self) -> float | None:
        """The battery fraction the way home needs now (None: no estimate)."""
        if not self.config.homing or not self.memory.reliable:
            return None
        return self.drain.home_charge(self.way_home(), self.config.battery_critical)

    def way_home(self) -> float:
        if self.homing is not None and self.homing.phase is not Phase.GAVE_UP and self.pose is not None:
            assert self._plan is not None
            return homing.way_home(self.pose, self._plan.trail, self._plan.cumulative, self.homing.k)
        return self.memory.home_m(self.pose)

    def _homing_active(self) -> bool:
        return self.homing is not None and self.homing.phase is not Phase.GAVE_UP

    # -- SEEKING_DOCK -----------------------------------------------------------------------

    def steer(self, now: float, perception: Perception, near: Callable[[], np.ndarray]) -> Steer | None:
        """The way home this step, or None: explore for the dock (the reason in `fallback`).
        `near()`: (N, 2) points the shield's near-field memory holds (robot frame): what the
        camera no longer sees beside the body blocks a straight cut too."""
        if not self.config.homing:
            self.fallback = "homing is off (the homing parameter)"
            return None
        if not self.memory.reliable:
            self.fallback = f"place memory unreliable: {self.memory.why}"
            self.homing = None            # a memory anchored again later is homed on afresh
            return None
        if self.pose is None:
            self.fallback = f"no fresh odometry ({self.odom.state})"
            return None
        assert self.memory.dock is not None
        if self.homing is None or self._plan is None or self._plan.dock != self.memory.dock:
            self._plan = homing.plan(self.memory.trail().copy(), self.memory.dock, self.nav, self.geo)
        if self.homing is None:
            self._homing_anchors = self.memory.anchors
            self.homing = homing.begin(now, self.pose, self._plan)
        p, pose = self.config.perception, self.pose
        if self._slopes is None or len(self._slopes) != len(perception.ranges):
            self._slopes = homing.column_slopes(len(perception.ranges), self.geo.hfov_deg)

        def points() -> np.ndarray:       # homing asks only when it chooses a target
            assert self._slopes is not None
            local = np.concatenate([homing.depth_points(perception.ranges, perception.unknown, p.min_range,
                                                        p.max_range, self.geo, self._slopes), near()])
            current = homing.offsets(local, pose.yaw)
            self._seen.add(current, pose, now)
            return homing.blocking(np.concatenate([current, self._seen.offsets(pose)]), pose, self.nav, self.geo)

        self.homing, s = homing.home_step(self.homing, pose, self._plan, points, now, self.nav, self.geo)
        sx, sy = homing.staging_point(self.memory.dock, self.geo)
        self._clear_to_staging = (s.kind == "drive" and s.target is not None and s.reason == homing.CUT_REASON
                                  and math.isclose(s.target[0], sx) and math.isclose(s.target[1], sy))
        if s.kind == "none":
            self.fallback = s.reason
            return None
        self.fallback = ""
        return s

    def defers_docking(self) -> bool:
        """Homing with a reliable memory brings the robot to the staging point, the way it left
        the dock, before DOCKING takes over: a dock seen from across a room is approached in a
        straight line that may graze what stands between (the docking's approach has only the
        shield ahead), so it hands over only near the staging point and with the straight line to it
        clear of what homing has seen close by. Detections on the way still correct the dock."""
        h, dock, pose = self.homing, self.memory.dock, self.pose
        if h is None or h.phase not in (Phase.FOLLOW, Phase.AVOID) or dock is None or pose is None \
                or not self.memory.reliable:
            return False
        sx, sy = homing.staging_point(dock, self.geo)
        near = math.hypot(sx - pose.x, sy - pose.y) <= self.nav.handover_m
        return not (near and self._clear_to_staging)

    def vetoed(self, now: float) -> None:
        if self.homing is not None:
            self.homing = homing.vetoed(self.homing, now)

    def seek_detail(self, mode: Mode) -> str:
        """Which step of the seek is under way, for a HUMAN_ASSIST reason."""
        if mode is not Mode.SEEKING_DOCK:
            return ""
        if self._homing_active() and self.pose is not None:
            return f"while homing, {self.way_home():.1f} m from the dock"
        return f"while exploring for the dock ({self.fallback or 'no place memory'})"

    def trail(self) -> np.ndarray | None:
        return self.memory.trail().copy() if self.memory.reliable else None

    def diagnostics(self) -> dict[str, Any]:
        m, h = self.memory, self.homing
        unreliable = self.odom.breaks and not m.reliable and self.odom.state != "waiting"
        charge = self.home_charge()
        return {
            "odometry": {"state": self.odom.state, "breaks": self.odom.breaks, "refused": self.odom.track.refused,
                         "warn": m.why if unreliable else ""},
            "place": {"reliable": m.reliable, "why": m.why, "crumbs": m.n, "trail_m": round(m.length_m, 2),
                      "way_home_m": None if not m.reliable else round(self.way_home(), 2),
                      "dock": None if m.dock is None else [round(v, 3) for v in m.dock],
                      "drain_per_m": None if self.drain.per_m is None else float(f"{self.drain.per_m:.3g}"),
                      "home_charge": None if charge is None else round(charge, 4),
                      "homing": "" if h is None else h.phase.value, "fallback": self.fallback},
        }

    # -- checkpoint state -------------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, meta = self.memory.get_state()
        arrays["drain"] = np.array(self.drain.get_state())
        odom_arrays, odom_meta = self.odom.get_state()
        arrays.update({f"odom.{k}": v for k, v in odom_arrays.items()})
        return arrays, {"memory": meta, "odom": odom_meta, "driven_m": self._driven_m}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any], exact: bool) -> None:
        """The memory always (a restart must still know the way home); whether it still holds
        is checked against the first odometry after a restart (not exact)."""
        memory = PlaceMemory(self.nav)
        memory.set_state(arrays, meta["memory"])
        drain = DrainEstimate(self.nav)
        drain.set_state(list(np.asarray(arrays["drain"], dtype=np.float64).ravel()))
        if exact:
            odom = OdomTracker(self.nav)
            odom.set_state({k[5:]: v for k, v in arrays.items() if k.startswith("odom.")}, meta["odom"])
            self.odom = odom
        self.memory, self.drain, self._driven_m = memory, drain, float(meta["driven_m"])
        self._verify = not exact
