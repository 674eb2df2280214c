"""The dock's pose in the robot frame, and how it moves as the robot drives (controller/mission/docking.py).

Pure geometry, REP 103 (x forward, y left): (x, y) is the centre of the dock's front face
and yaw its outward normal, as `detected_dock_pose` gives it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from controller.geometry import wrap_angle


class DockPose(NamedTuple):
    """The dock face in the robot frame: centre (x, y), outward normal yaw."""
    x: float
    y: float
    yaw: float


def dead_reckon(pose: DockPose, linear: float, angular: float, dt: float) -> DockPose:
    """The dock in the robot frame after the robot drove (linear, angular) for dt (exact arc)."""
    dtheta = angular * dt
    if abs(dtheta) < 1e-9:
        mx, my = linear * dt, 0.0
    else:
        radius = linear / angular
        mx, my = radius * math.sin(dtheta), radius * (1.0 - math.cos(dtheta))
    c, s = math.cos(dtheta), math.sin(dtheta)
    px, py = pose.x - mx, pose.y - my
    return DockPose(c * px + s * py, -s * px + c * py, wrap_angle(pose.yaw - dtheta))


def blend(carried: DockPose, seen: DockPose, weight: float) -> DockPose:
    yaw = wrap_angle(carried.yaw + weight * wrap_angle(seen.yaw - carried.yaw))
    return DockPose(carried.x + weight * (seen.x - carried.x), carried.y + weight * (seen.y - carried.y), yaw)
