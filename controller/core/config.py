"""The controller's configuration: the ROS parameters (docs/ros.md) and the pieces they set.

One frozen dataclass, validated at construction; the node maps its parameters onto it. It is
the one source of every default: the sub-configs it builds (ModeConfig, DockingConfig,
ShieldConfig, NearFieldConfig) have none of their own, so build them with its *_config()
methods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller import validation
from controller.errors import UserInputError
from controller.mission.docking import DockingConfig
from controller.mission.modes import ModeConfig
from controller.navigation.config import NavigationConfig
from controller.perception.fusion import PerceptionConfig
from controller.perception.kalman import ColumnFilterConfig, RangeFilterConfig
from controller.perception.stack import MEMORY_SIZES
from controller.policy.contract import ExpectedContract
from controller.policy.place_input import PlaceInput
from controller.safety.near_field import NearFieldConfig
from controller.safety.shield import ShieldConfig


class ControllerConfigError(UserInputError):
    pass


def _positive(owner: object, *names: str) -> None:
    # Unqualified names: they are the node's ROS parameter names.
    validation.positive(owner, *names, error=ControllerConfigError, qualified=False)


# The docking state machine's tolerances that were bare numbers in docking.py, now ROS
# parameters: name -> (low, high, low exclusive). ControllerConfig checks them against these
# ranges, and controller/ros/parameters.py takes its ranges from here.
DOCK_TOLERANCES: dict[str, tuple[float, float, bool]] = {
    "dock_pursuit_lateral_factor": (0.0, 10.0, False),
    "dock_pursuit_heading_deg": (0.0, 90.0, True),
    "dock_staged_short_factor": (0.0, 10.0, False),
    "dock_passed_factor": (0.0, 10.0, False),
    "dock_passed_bearing_deg": (0.0, 180.0, True),
    "dock_approach_turn_deg": (0.0, 180.0, True),
    "dock_pursuit_min_distance": (0.0, 0.5, True),
}


def range_text(low: float, high: float, above: bool) -> str:
    return f"a number in {'(' if above else '['}{low:g}, {high:g}]"


@dataclass(frozen=True)
class ControllerConfig:
    memory_frames: int = 5
    # What the model is fed after the stack (controller/policy/place_input.py): None for frames
    # only, the paper's; a model declaring another is refused. The node takes it from the model.
    place_input: PlaceInput | None = None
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
    # SEEKING_DOCK goes home along the place memory first (controller/navigation/, docs/docking.md,
    # Homing), and LOW_BATTERY also fires when the charge left is what the way home needs.
    homing: bool = True
    docking_timeout_s: float = 120.0      # DOCKING in all (every attempt): HUMAN_ASSIST
    robot_radius: float = 0.175           # m, centre to bumper: the docked pose and the dock exception
    undock_distance: float = 0.3          # m reversed off the dock before turning away
    near_field_memory_s: float = 3.0      # the shield remembers close returns this long (0: off)
    contact_memory_s: float = 30.0        # ... and bumper contacts this long (0: off; controller/safety/contact.py)
    # The mission modes' (controller/mission/modes.py).
    dock_lost_s: float = 3.0              # DOCKING without the dock in view (nor held) this long: SEEKING_DOCK
    charging_lost_s: float = 2.0          # CHARGING without a charging BatteryState this long: SEEKING_DOCK
    # The docking state machine's (controller/mission/docking.py; docs/docking.md).
    dock_staging_tolerance: float = 0.06  # m: close enough to the staging point to align
    dock_align_tolerance_deg: float = 3.0  # heading error at which DRIVE_IN starts
    dock_lateral_tolerance: float = 0.035  # m off the dock's axis in the last dock_lookahead: back off and retry
    dock_heading_tolerance_deg: float = 12.0  # heading error in the last dock_lookahead: back off and retry
    dock_approach_speed: float = 0.15     # m/s to the staging pose
    dock_contact_speed: float = 0.02      # m/s, creeping at the face while charging is confirmed
    dock_min_turn: float = 0.15           # rad/s: below this a differential base stalls
    dock_lookahead: float = 0.25          # m along the axis the drive-in steers toward
    dock_phase_timeout_s: float = 30.0    # any one phase longer than this: the attempt failed
    dock_blocked_timeout_s: float = 4.0   # something between robot and dock this long: the attempt failed
    dock_hold_s: float = 10.0             # dead reckoning trusted this long in APPROACH/ALIGN
    dock_fresh_s: float = 1.0             # DRIVE_IN starts only on a detection this recent
    dock_detection_weight: float = 0.5    # a new detection's weight against the carried estimate
    dock_margin: float = 0.12             # m: readings this much nearer than the dock are obstacles
    dock_ir_min_range: float = 0.2        # m: an IR -Inf (too close) is the dock only this near
    undock_turn_rad: float = math.pi      # UNDOCKING turns away this far after reversing
    # ... and its tolerances that were bare numbers there (ROS parameters; ranges in DOCK_TOLERANCES):
    dock_pursuit_lateral_factor: float = 2.5  # DRIVE_IN before the last dock_lookahead: off the axis by more
    #                                           than dock_lateral_tolerance + this x dock_staging_tolerance fails
    dock_pursuit_heading_deg: float = 35.0  # DRIVE_IN before the last dock_lookahead: heading error that fails
    dock_staged_short_factor: float = 2.5  # APPROACH blocked within this x dock_staging_tolerance: align there
    dock_passed_factor: float = 2.0       # APPROACH within this x dock_staging_tolerance, and ...
    dock_passed_bearing_deg: float = 60.0  # ... the staging point more than this off the heading: passed, align
    dock_approach_turn_deg: float = 20.0  # APPROACH turns in place while the staging point is this far off
    dock_pursuit_min_distance: float = 0.05  # m: a pursuit point this near steers along the axis instead
    # The shield's near-field memory (controller/safety/near_field.py).
    near_field_bearings_deg: tuple[float, float, float] = (30.0, 0.0, -30.0)   # IR left, centre, right (REP 103)
    near_field_ir_min_range: float = 0.1  # m: an IR -Inf (closer than this) is kept at half of it
    near_field_near_range: float = 0.25   # m from the rim: IR returns beyond this are not kept
    near_field_margin: float = 0.03       # m of lateral clearance beyond robot_radius
    near_field_ahead: float = 0.1         # m of forward travel a kept point must leave free
    # Camera returns nearer than near_field_depth_near are kept too (the nearest of each block of
    # near_field_column_stride columns), since a camera with a 0.5 m minimum range loses a corner it
    # drives past; 1.5 m, so one that a zigzag brings into the blind wedge beside the body is kept
    # from where it was last seen (0.8 m missed some, models/REPORT.md).
    near_field_camera_hfov_deg: float = 58.0
    near_field_camera_forward: float = 0.1  # m, lens ahead of the robot's centre
    near_field_depth_near: float = 1.5
    near_field_column_stride: int = 4
    # Bumper contacts, kept as an arc of rim points (controller/safety/contact.py): centred on a kept
    # return within contact_touch_range of the rim, else the leading half (+-contact_arc_deg: 80, as a
    # forward step cannot touch the rim at 90 deg); forward is vetoed while a point lies within
    # contact_ahead of the body's swept path, and a point further than contact_range is dropped.
    contact_arc_deg: float = 80.0
    contact_touch_range: float = 0.08
    contact_ahead: float = 0.15
    contact_range: float = 1.5
    navigation: NavigationConfig = field(default_factory=NavigationConfig)   # odometry, trail, homing, energy
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    column_filter: ColumnFilterConfig = field(default_factory=ColumnFilterConfig)
    range_filter: RangeFilterConfig = field(default_factory=RangeFilterConfig)

    def __post_init__(self) -> None:
        if self.memory_frames not in MEMORY_SIZES or isinstance(self.memory_frames, bool):
            raise ControllerConfigError(f"memory_frames = {self.memory_frames!r}: expected one of {MEMORY_SIZES}")
        if self.place_input is not None and not isinstance(self.place_input, PlaceInput):
            raise ControllerConfigError(f"place_input = {self.place_input!r}: expected None or a PlaceInput")
        _positive(self, "control_rate_hz", "safety_stop_distance", "linear_speed", "angular_speed",
                  "sensor_timeout_s", "battery_timeout_s", "future_tolerance_s", "backoff_s",
                  "backoff_speed", "dock_speed", "dock_turn_gain", "dock_staging_distance", "dock_contact_timeout_s",
                  "seek_timeout_s", "docking_timeout_s", "robot_radius", "undock_distance", "dock_lost_s",
                  "charging_lost_s", "dock_staging_tolerance", "dock_align_tolerance_deg", "dock_lateral_tolerance",
                  "dock_heading_tolerance_deg", "dock_approach_speed", "dock_contact_speed", "dock_min_turn",
                  "dock_lookahead", "dock_phase_timeout_s", "dock_blocked_timeout_s", "dock_hold_s", "dock_fresh_s",
                  "dock_margin", "dock_ir_min_range", "undock_turn_rad", "near_field_ir_min_range",
                  "near_field_near_range", "near_field_ahead", "near_field_depth_near", "contact_touch_range",
                  "contact_ahead", "contact_range")
        validation.non_negative(self, "near_field_margin", "near_field_camera_forward", error=ControllerConfigError,
                                qualified=False)
        if not (validation.is_number(self.dock_detection_weight) and 0.0 < self.dock_detection_weight <= 1.0):
            raise ControllerConfigError(f"dock_detection_weight = {self.dock_detection_weight!r}: expected a weight "
                                        "in (0, 1]")
        if self.control_rate_hz > 100:
            raise ControllerConfigError(f"control_rate_hz = {self.control_rate_hz!r}: expected at most 100 Hz")
        if not isinstance(self.homing, bool):
            raise ControllerConfigError(f"homing = {self.homing!r}: expected true or false")
        if not isinstance(self.navigation, NavigationConfig):
            raise ControllerConfigError(f"navigation = {self.navigation!r}: expected a NavigationConfig")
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
        if not (validation.is_number(self.contact_memory_s) and 0.0 <= self.contact_memory_s <= 300.0):
            raise ControllerConfigError(f"contact_memory_s = {self.contact_memory_s!r}: expected seconds in "
                                        "[0, 300] (0 = off)")
        if not (validation.is_number(self.contact_arc_deg) and 0.0 <= self.contact_arc_deg <= 90.0):
            raise ControllerConfigError(f"contact_arc_deg = {self.contact_arc_deg!r}: expected degrees in [0, 90]")
        for name, (low, high, above) in DOCK_TOLERANCES.items():
            value = getattr(self, name)
            if not (validation.is_number(value) and (value > low if above else value >= low) and value <= high):
                raise ControllerConfigError(f"{name} = {value!r}: expected {range_text(low, high, above)}")
        try:
            self.mode_config()
            self.near_field_config()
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
                          dock_lost_s=self.dock_lost_s, charging_lost_s=self.charging_lost_s,
                          undock_s=back_s + turn_s)

    def docking_config(self) -> DockingConfig:
        return DockingConfig(
            robot_radius=self.robot_radius, staging_distance=self.dock_staging_distance,
            staging_tolerance=self.dock_staging_tolerance, align_tolerance_deg=self.dock_align_tolerance_deg,
            lateral_tolerance=self.dock_lateral_tolerance, heading_tolerance_deg=self.dock_heading_tolerance_deg,
            approach_speed=self.dock_approach_speed, dock_speed=self.dock_speed,
            contact_speed=self.dock_contact_speed, backoff_speed=self.backoff_speed, turn_gain=self.dock_turn_gain,
            max_turn=self.angular_speed, min_turn=self.dock_min_turn, lookahead=self.dock_lookahead,
            contact_timeout_s=self.dock_contact_timeout_s, phase_timeout_s=self.dock_phase_timeout_s,
            blocked_timeout_s=self.dock_blocked_timeout_s, attempts=self.dock_attempts, hold_s=self.dock_hold_s,
            fresh_s=self.dock_fresh_s, detection_weight=self.dock_detection_weight, dock_margin=self.dock_margin,
            ir_min_range=self.dock_ir_min_range, undock_distance=self.undock_distance,
            undock_turn_rad=self.undock_turn_rad,
            pursuit_lateral_factor=self.dock_pursuit_lateral_factor,
            pursuit_heading_deg=self.dock_pursuit_heading_deg, staged_short_factor=self.dock_staged_short_factor,
            passed_factor=self.dock_passed_factor, passed_bearing_deg=self.dock_passed_bearing_deg,
            approach_turn_deg=self.dock_approach_turn_deg, pursuit_min_distance=self.dock_pursuit_min_distance)

    def shield_config(self) -> ShieldConfig:
        p = self.perception
        (l0, l1), (c0, c1), (r0, r1) = p.ir_sections
        return ShieldConfig(stop_distance=self.safety_stop_distance, ahead_columns=(c0, c1),
                            left_columns=(l0, l1), right_columns=(r0, r1))

    def near_field_config(self) -> NearFieldConfig:
        return NearFieldConfig(
            robot_radius=self.robot_radius, bearings_deg=self.near_field_bearings_deg,
            min_range=self.near_field_ir_min_range, near_range=self.near_field_near_range,
            margin=self.near_field_margin, ahead=self.near_field_ahead, memory_s=float(self.near_field_memory_s),
            camera_hfov_deg=self.near_field_camera_hfov_deg, camera_forward=self.near_field_camera_forward,
            depth_near=self.near_field_depth_near, column_stride=self.near_field_column_stride,
            contact_memory_s=float(self.contact_memory_s), contact_ahead=self.contact_ahead,
            contact_range=self.contact_range, contact_arc_deg=self.contact_arc_deg,
            contact_touch_range=self.contact_touch_range)

    def expected_contract(self) -> ExpectedContract:
        p = self.perception
        return ExpectedContract(
            memory_frames=self.memory_frames, columns=p.columns, band_rows=p.band_rows,
            depth_range=(p.min_range, p.max_range), ir_sections=p.ir_sections, ir_threshold=p.ir_threshold,
            control_period_s=self.control_period_s, place_input=self.place_input,
        )

    def action_velocities(self) -> tuple[tuple[float, float], ...]:
        """(linear, angular) for 0 left, 1 right, 2 forward; REP 103 (positive angular = left)."""
        return ((0.0, self.angular_speed), (0.0, -self.angular_speed), (self.linear_speed, 0.0))
