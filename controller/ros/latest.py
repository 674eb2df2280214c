"""What the node's subscriptions keep (controller/ros/node.py): the newest reading of each
sensor, converted by controller/ros/conversions.py, and why a message was refused.

A callback only converts and stores; the control tick takes `readings()`. A malformed message
is refused, never a crash, and its problem is reported (in the node's diagnostics) until a good
one comes. No rclpy here: the node passes its logger and its clock's time in.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.perception.readings import DepthReading, RangeReading, Readings, dock_frame_problem
from controller.ros import conversions as rc

SENSORS = ("depth", "battery", "dock", "bumper", "odom")
IR_SENSORS = 3          # ir/left, ir/center, ir/right
WARN_EVERY_S = 5.0      # a refused message's warning, at most this often


class LatestReadings:
    """`problems` is the node's dict of problems for diagnostics (QoS mismatches go there too);
    `logger` an rclpy logger, whose warnings are throttled per call site, as the node's were."""

    def __init__(self, logger: Any, problems: dict[str, str]) -> None:
        self._logger = logger
        self.problems = problems
        self._latest: dict[str, Any] = dict.fromkeys(SENSORS)
        self._ir: list[tuple[float, float] | None] = [None] * IR_SENSORS
        self._ir_reading: RangeReading | None = None

    def readings(self) -> Readings:
        latest = self._latest
        return Readings(latest["depth"], self._ir_reading, latest["battery"], latest["dock"], latest["bumper"],
                        odom=latest["odom"])

    def _store(self, name: str, convert: Any, msg: Any) -> None:
        try:
            self._latest[name] = convert(msg)
        except ValueError as error:      # a malformed message is refused, never a crash
            self.problems[name] = str(error)
            self._logger.warning(f"{name}: message refused: {error}", throttle_duration_sec=WARN_EVERY_S)
        else:
            self.problems.pop(name, None)   # reported until a good message comes

    def depth(self, msg: Any) -> None:
        self._store("depth", lambda m: DepthReading(rc.image_to_depth(m), rc.stamp_of(m)), msg)

    def battery(self, msg: Any) -> None:
        self._store("battery", rc.battery_to_reading, msg)

    def dock(self, msg: Any) -> None:
        problem = dock_frame_problem(msg.header.frame_id)
        if problem is not None:      # never drive toward a pose in another frame
            self.problems["dock"] = f"detected_dock_pose: {problem}"
            self._logger.warning(f"dock: message refused: {problem}", throttle_duration_sec=WARN_EVERY_S)
            return
        self._store("dock", rc.pose_to_dock, msg)

    def odom(self, msg: Any) -> bool:
        """False (and refused) for a pose in another frame, or of another body: no way home."""
        problem = rc.odometry_problem(msg)
        if problem is not None:
            self.problems["odom"] = f"odom: {problem}"
            self._logger.warning(f"odom: message refused: {problem}", throttle_duration_sec=WARN_EVERY_S)
            return False
        self._store("odom", rc.odometry_to_reading, msg)
        return True

    def bumper(self, msg: Any, now: float) -> None:
        """A Bool has no stamp: it takes the node's clock at arrival (`now`). Under use_sim_time
        that clock reads 0 until the first /clock, and a bumper stamped 0 would read as stale at
        the first tick (a SAFE_STOP held until the next bumper): it is dropped, the next one
        counts. The callbacks of one tick need not run in publishing order (the bumper goes out
        after /clock), so this happens whenever the first bumper beats the first /clock."""
        if now > 0.0:
            self._store("bumper", lambda m: rc.bool_to_bumper(m, now), msg)

    def ir(self, index: int, msg: Any) -> None:
        """The core takes the three sensors as one reading, stamped by the oldest of them:
        a sensor that stops publishing makes the whole reading stale, as it should."""
        self._ir[index] = (rc.range_to_value(msg), rc.stamp_of(msg))
        if all(self._ir):
            values, stamps = zip(*self._ir, strict=False)
            self._ir_reading = RangeReading(np.array(values, dtype=np.float32), min(stamps))
