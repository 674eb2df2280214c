"""The controller's configuration: the ROS parameters of docs/design.md §3 and the pieces they set.

One frozen dataclass, validated at construction; the node maps its parameters onto it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller import validation
from controller.errors import UserInputError
from controller.mission.docking import DockingConfig
from controller.mission.modes import ModeConfig
from controller.perception.fusion import PerceptionConfig
from controller.perception.kalman import ColumnFilterConfig, RangeFilterConfig
from controller.perception.stack import MEMORY_SIZES
from controller.policy.contract import ExpectedContract
from controller.safety.near_field import NearFieldConfig
from controller.safety.shield import ShieldConfig


class ControllerConfigError(UserInputError):
    pass


def _positive(owner: object, *names: str) -> None:
    # Unqualified names: they are the node's ROS parameter names.
    validation.positive(owner, *names, error=ControllerConfigError, qualified=False)


@dataclass(frozen=True)
class ControllerConfig:
    memory_frames: int = 5
    control_rate_hz: float = 5.0
    learning: bool = False
    epsilon: float | None = None          # None: the paper's schedule while learning, 0 when deployed
    turn_commitment: bool = True          # a turn keeps its direction until forward (onnx_policy.commit_turn)
    safety_stop_distance: float = 0.35
    linear_speed: float = 0.25
    angular_speed: float = 0.8
    sensor_timeout_s: float = 0.5
    battery_timeout_s: float = 5.0
    battery_low: float = 0.2
    # 0.95, the docking work's default. 0.8 is the documented choice for more exploring time or pack life: a
    # Li-ion pack charges at constant current to about 80 % and then tapers (constant voltage),
    # so the last 15 % take about as long as the first 60 %; cycling 20-80 % also ages the pack
    # least. docs/docking.md.
    battery_resume: float = 0.95
    battery_critical: float = 0.1         # SEEKING_DOCK below this calls a human (0 = never)
    future_tolerance_s: float = 0.05      # a stamp this far ahead of `now` is a clock fault, not data
    backoff_s: float = 1.0                # after a bumper contact: reverse this long
    backoff_speed: float = 0.1
    dock_speed: float = 0.08              # final approach to the dock
    dock_turn_gain: float = 1.5
    dock_staging_distance: float = 0.5    # m out from the docked pose along the dock's normal
    dock_attempts: int = 3                # drive-in tries before HUMAN_ASSIST
    dock_contact_timeout_s: float = 3.0   # at the dock without charging: the attempt failed
    seek_timeout_s: float = 600.0         # SEEKING_DOCK without a dock in view: HUMAN_ASSIST
    seek_epsilon: float = 0.3             # random actions while seeking the dock (the shield still on)
    seek_scan_period_s: float = 30.0      # a full turn in place to look for the dock, every this long (0: never)
    docking_timeout_s: float = 120.0      # DOCKING in all (every attempt): HUMAN_ASSIST
    robot_radius: float = 0.175           # m, centre to bumper: the docked pose and the dock exception
    undock_distance: float = 0.3          # m reversed off the dock before turning away
    # The shield remembers close returns this long (0: off; controller/safety/near_field.py).
    near_field_memory_s: float = 3.0
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    column_filter: ColumnFilterConfig = field(default_factory=ColumnFilterConfig)
    range_filter: RangeFilterConfig = field(default_factory=RangeFilterConfig)

    def __post_init__(self) -> None:
        if self.memory_frames not in MEMORY_SIZES or isinstance(self.memory_frames, bool):
            raise ControllerConfigError(f"memory_frames = {self.memory_frames!r}: expected one of {MEMORY_SIZES}")
        _positive(self, "control_rate_hz", "safety_stop_distance", "linear_speed", "angular_speed",
                  "sensor_timeout_s", "battery_timeout_s", "future_tolerance_s", "backoff_s",
                  "backoff_speed", "dock_speed", "dock_turn_gain", "dock_staging_distance", "dock_contact_timeout_s",
                  "seek_timeout_s", "docking_timeout_s", "robot_radius", "undock_distance")
        if self.control_rate_hz > 100:
            raise ControllerConfigError(f"control_rate_hz = {self.control_rate_hz!r}: expected at most 100 Hz")
        if not (validation.is_number(self.seek_epsilon) and 0.0 <= self.seek_epsilon <= 1.0):
            raise ControllerConfigError(f"seek_epsilon = {self.seek_epsilon!r}: expected a probability in [0, 1]")
        if not (validation.is_number(self.seek_scan_period_s) and (self.seek_scan_period_s == 0.0 or
                                                                    self.seek_scan_period_s > self.seek_scan_s)):
            raise ControllerConfigError(f"seek_scan_period_s = {self.seek_scan_period_s!r}: expected 0 (never) or "
                                        f"seconds > one full turn ({self.seek_scan_s:.2f} s at angular_speed)")
        if self.epsilon is not None and not (isinstance(self.epsilon, (int, float)) and 0.0 <= self.epsilon <= 1.0):
            raise ControllerConfigError(f"epsilon = {self.epsilon!r}: expected None or a probability in [0, 1]")
        if not (validation.is_number(self.near_field_memory_s) and 0.0 <= self.near_field_memory_s <= 10.0):
            raise ControllerConfigError(f"near_field_memory_s = {self.near_field_memory_s!r}: expected seconds in "
                                        "[0, 10] (0 = off)")
        try:
            self.mode_config()
            self.shield_config()
            self.docking_config()
        except ValueError as err:
            raise ControllerConfigError(str(err)) from None

    @property
    def seek_scan_s(self) -> float:
        """One full turn in place at angular_speed."""
        return 2.0 * math.pi / self.angular_speed

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def mode_config(self) -> ModeConfig:
        back_s, turn_s = self.docking_config().undock_times(self.angular_speed)
        return ModeConfig(battery_low=self.battery_low, battery_resume=self.battery_resume,
                          battery_critical=self.battery_critical, battery_timeout_s=self.battery_timeout_s,
                          seek_timeout_s=self.seek_timeout_s, docking_timeout_s=self.docking_timeout_s,
                          undock_s=back_s + turn_s)

    def docking_config(self) -> DockingConfig:
        return DockingConfig(robot_radius=self.robot_radius, staging_distance=self.dock_staging_distance,
                             dock_speed=self.dock_speed, backoff_speed=self.backoff_speed,
                             turn_gain=self.dock_turn_gain, max_turn=self.angular_speed,
                             contact_timeout_s=self.dock_contact_timeout_s, attempts=self.dock_attempts,
                             undock_distance=self.undock_distance)

    def shield_config(self) -> ShieldConfig:
        p = self.perception
        (l0, l1), (c0, c1), (r0, r1) = p.ir_sections
        return ShieldConfig(stop_distance=self.safety_stop_distance, ahead_columns=(c0, c1),
                            left_columns=(l0, l1), right_columns=(r0, r1))

    def near_field_config(self) -> NearFieldConfig:
        return NearFieldConfig(robot_radius=self.robot_radius, memory_s=float(self.near_field_memory_s))

    def expected_contract(self) -> ExpectedContract:
        p = self.perception
        return ExpectedContract(
            memory_frames=self.memory_frames, columns=p.columns, band_rows=p.band_rows,
            depth_range=(p.min_range, p.max_range), ir_sections=p.ir_sections, ir_threshold=p.ir_threshold,
            control_period_s=self.control_period_s,
        )

    def action_velocities(self) -> tuple[tuple[float, float], ...]:
        """(linear, angular) for 0 left, 1 right, 2 forward; REP 103 (positive angular = left)."""
        return ((0.0, self.angular_speed), (0.0, -self.angular_speed), (self.linear_speed, 0.0))
