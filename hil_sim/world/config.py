"""Frozen configuration of the simulated robot world.

Every number that shapes the simulation lives here, validated at construction so a
bad value fails with a message naming it, never as a pybullet error later. The
reasons behind the defaults are in docs/world.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from controller import validation
from controller.errors import UserInputError
from hil_sim.world.grid import MapConfig, MapError


class ConfigError(UserInputError):
    """A configuration value is out of its valid range."""


def _fail(owner: object, name: str, expected: str) -> None:
    validation.fail(owner, name, expected, ConfigError)


def _check_positive(owner: object, *names: str) -> None:
    validation.positive(owner, *names, error=ConfigError)


def _check_non_negative(owner: object, *names: str) -> None:
    validation.non_negative(owner, *names, error=ConfigError)


def _check_probability(owner: object, *names: str) -> None:
    validation.probability(owner, *names, error=ConfigError)


@dataclass(frozen=True)
class RobotConfig:
    """A Kobuki-like differential-drive base."""

    radius: float = 0.175
    height: float = 0.12
    mass: float = 2.35
    # Discrete actions of docs/design.md §1 as (linear m/s, angular rad/s); 0 left, 1 right, 2 forward.
    # REP 103: positive angular velocity turns left (counter-clockwise seen from above).
    linear_speed: float = 0.25
    angular_speed: float = 0.8
    turn_linear_speed: float = 0.0

    def __post_init__(self) -> None:
        _check_positive(self, "radius", "height", "mass", "linear_speed", "angular_speed")
        _check_non_negative(self, "turn_linear_speed")
        if self.radius > 1.0:
            _fail(self, "radius", "at most 1.0 m for a Kobuki-class robot")

    def action_velocities(self) -> tuple[tuple[float, float], ...]:
        """(linear, angular) for actions 0 left, 1 right, 2 forward."""
        return (
            (self.turn_linear_speed, self.angular_speed),
            (self.turn_linear_speed, -self.angular_speed),
            (self.linear_speed, 0.0),
        )


@dataclass(frozen=True)
class DepthNoise:
    """Kinect-like noise: sigma(z) = base + quadratic * z**2, plus random pixel dropout."""

    enabled: bool = True
    sigma_base: float = 0.0
    sigma_quadratic: float = 0.0025  # about 1.5 mm at 0.75 m, 6 cm at 5 m (Khoshelham & Elberink 2012)
    dropout: float = 0.01

    def __post_init__(self) -> None:
        _check_non_negative(self, "sigma_base", "sigma_quadratic")
        _check_probability(self, "dropout")


@dataclass(frozen=True)
class CameraConfig:
    """A Kinect-like depth camera on the robot's top plate."""

    width: int = 80
    height: int = 60
    hfov_deg: float = 58.0
    mount_height: float = 0.3
    mount_forward: float = 0.1
    # Tilted up so the lowest image row meets the floor beyond max_range: the paper's
    # band (rows 40-60) then sees obstacles, never the floor. See docs/world.md.
    pitch_deg: float = 20.0
    min_range: float = 0.5
    max_range: float = 5.0
    near_plane: float = 0.05
    far_plane: float = 10.0
    noise: DepthNoise = field(default_factory=DepthNoise)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 1280:
                _fail(self, name, "an integer number of pixels in [1, 1280]")
        if not validation.is_number(self.hfov_deg) or not 1.0 <= self.hfov_deg <= 170.0:
            _fail(self, "hfov_deg", "a field of view in degrees in [1, 170]")
        if not validation.is_number(self.pitch_deg) or abs(self.pitch_deg) >= 80.0:
            _fail(self, "pitch_deg", "a tilt in degrees within (-80, 80)")
        _check_positive(self, "mount_height", "min_range", "max_range", "near_plane", "far_plane")
        _check_non_negative(self, "mount_forward")
        if self.max_range <= self.min_range:
            _fail(self, "max_range", f"> min_range ({self.min_range})")
        if not self.near_plane < self.min_range:
            _fail(self, "near_plane", f"< min_range ({self.min_range})")
        if not self.far_plane > self.max_range:
            _fail(self, "far_plane", f"> max_range ({self.max_range})")

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view from the horizontal one and square pixels."""
        half = math.atan(math.tan(math.radians(self.hfov_deg) / 2.0) * self.height / self.width)
        return math.degrees(2.0 * half)


@dataclass(frozen=True)
class IRConfig:
    """Three Sharp-like IR rangers on the bumper ring, REP 117 readings."""

    # left, centre, right; REP 103 bearings (positive = to the robot's left).
    bearings_deg: tuple[float, float, float] = (30.0, 0.0, -30.0)
    mount_height: float = 0.1
    min_range: float = 0.1
    max_range: float = 1.5
    noise_sigma: float = 0.01
    noise_relative: float = 0.02
    noise_enabled: bool = True

    def __post_init__(self) -> None:
        if len(self.bearings_deg) != 3 or not all(validation.is_number(b) for b in self.bearings_deg):
            _fail(self, "bearings_deg", "three finite bearings in degrees")
        _check_positive(self, "mount_height", "min_range", "max_range")
        _check_non_negative(self, "noise_sigma", "noise_relative")
        if self.max_range <= self.min_range:
            _fail(self, "max_range", f"> min_range ({self.min_range})")


@dataclass(frozen=True)
class BatteryConfig:
    """A Kobuki 4S Li-ion pack (14.8 V, 2200 mAh) powering the base and a Jetson."""

    capacity_wh: float = 32.0
    initial_fraction: float = 1.0
    idle_power_w: float = 9.0          # Jetson, depth camera, IR
    drive_power_w_per_mps: float = 16.0  # extra while driving at 1 m/s
    turn_power_w_per_radps: float = 4.0
    charge_power_w: float = 30.0
    voltage_empty: float = 13.2
    voltage_full: float = 16.8
    full_threshold: float = 0.99

    def scaled(self, drain: float = 1.0, charge: float = 1.0, initial: float | None = None) -> BatteryConfig:
        """The same pack drained `drain` times and charged `charge` times faster (short HIL runs)."""
        return replace(self, idle_power_w=self.idle_power_w * drain,
                       drive_power_w_per_mps=self.drive_power_w_per_mps * drain,
                       turn_power_w_per_radps=self.turn_power_w_per_radps * drain,
                       charge_power_w=self.charge_power_w * charge,
                       initial_fraction=self.initial_fraction if initial is None else initial)

    def __post_init__(self) -> None:
        _check_positive(self, "capacity_wh", "charge_power_w", "voltage_empty", "voltage_full")
        _check_non_negative(self, "idle_power_w", "drive_power_w_per_mps", "turn_power_w_per_radps")
        _check_probability(self, "initial_fraction", "full_threshold")
        if self.voltage_full <= self.voltage_empty:
            _fail(self, "voltage_full", f"> voltage_empty ({self.voltage_empty})")


@dataclass(frozen=True)
class DockConfig:
    """Charging contacts and the dock detector stand-in."""

    position_tolerance: float = 0.05
    yaw_tolerance_deg: float = 10.0
    detect_range: float = 2.5
    detect_noise_sigma: float = 0.0    # m on x and y, rad on yaw, per detection
    present: bool = True               # False: the map's dock site stays empty (never seen, never charges)

    def __post_init__(self) -> None:
        _check_positive(self, "position_tolerance", "yaw_tolerance_deg", "detect_range")
        _check_non_negative(self, "detect_noise_sigma")
        if not isinstance(self.present, bool):
            _fail(self, "present", "a bool")


@dataclass(frozen=True)
class SensorFaults:
    """Faults injected into one sensor stream, drawn per reading from a seeded RNG."""

    dropout: float = 0.0        # the reading is not delivered
    frozen: float = 0.0         # start repeating the last delivered reading ...
    frozen_steps: int = 10      # ... for this many readings
    nan_frame: float = 0.0      # the whole reading is NaN
    latency_s: float = 0.0      # delivered this late

    def __post_init__(self) -> None:
        _check_probability(self, "dropout", "frozen", "nan_frame")
        _check_non_negative(self, "latency_s")
        if not isinstance(self.frozen_steps, int) or isinstance(self.frozen_steps, bool) or self.frozen_steps < 1:
            _fail(self, "frozen_steps", "an integer >= 1")

    @property
    def active(self) -> bool:
        return any((self.dropout, self.frozen, self.nan_frame, self.latency_s))


@dataclass(frozen=True)
class FaultConfig:
    depth: SensorFaults = field(default_factory=SensorFaults)
    ir: SensorFaults = field(default_factory=SensorFaults)
    battery: SensorFaults = field(default_factory=SensorFaults)


@dataclass(frozen=True)
class MovingObstacles:
    """The paper's changing environment: movable boxes jump to new free places."""

    period_steps: int = 0  # 0 = never move
    min_distance_to_robot: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.period_steps, int) or isinstance(self.period_steps, bool) or self.period_steps < 0:
            _fail(self, "period_steps", "an integer >= 0")
        _check_positive(self, "min_distance_to_robot")


@dataclass(frozen=True)
class WorldConfig:
    family: str = "rooms"
    map: MapConfig = field(default_factory=MapConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    ir: IRConfig = field(default_factory=IRConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    dock: DockConfig = field(default_factory=DockConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    moving: MovingObstacles = field(default_factory=MovingObstacles)
    # One decision per control period (the paper leaves the rate open; docs/design.md §1, docs/world.md).
    control_period_s: float = 0.2
    physics_dt: float = 0.02
    # None = the map's seeded start; else (x, y, yaw), checked against the map.
    start_pose: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        from hil_sim.world.grid import MapFamily

        valid = [f.value for f in MapFamily]
        if self.family not in valid:
            _fail(self, "family", f"one of {valid}")
        _check_positive(self, "control_period_s", "physics_dt")
        if self.physics_dt > self.control_period_s:
            _fail(self, "physics_dt", f"<= control_period_s ({self.control_period_s})")
        if self.physics_dt > 0.05:
            _fail(self, "physics_dt", "<= 0.05 s for stable contacts")
        if self.start_pose is not None and (
            len(self.start_pose) != 3 or not all(validation.is_number(v) for v in self.start_pose)
        ):
            _fail(self, "start_pose", "None or three finite numbers (x, y, yaw)")
        if self.map.robot_radius != self.robot.radius:
            raise ConfigError(f"WorldConfig.map.robot_radius = {self.map.robot_radius!r}: "
                              f"expected the robot radius ({self.robot.radius})")

    @property
    def physics_substeps(self) -> int:
        return max(1, round(self.control_period_s / self.physics_dt))


__all__ = [
    "BatteryConfig", "CameraConfig", "ConfigError", "DepthNoise", "DockConfig", "FaultConfig",
    "IRConfig", "MapError", "MovingObstacles", "RobotConfig", "SensorFaults", "WorldConfig",
]
