"""Wheel odometry as a Kobuki-class base driver reports it: the true motion, drifted.

A Kobuki integrates its pose from two sources: the distance from the wheel encoders and the
heading from its factory-calibrated yaw gyro (the driver's default; encoder heading is worse,
it is where slip shows most). So the distance carries the wheels' errors (a per-run scale
error: the wheel diameter is not the nominal one; random slip, growing with the distance
driven) and the heading the gyro's (a per-run scale error, a residual bias left after the
start-up calibration that integrates with time, moving or not, and white rate noise: an angle
random walk). A heading error turns into a position error as the robot drives on.

`OdomDrift` is advanced with consecutive ground-truth poses; it integrates the drifted pose in
the `odom` frame, whose origin is the base's pose when the driver started (REP 105: (0, 0, 0)
at the start pose). Pure numpy, seeded by the generator given: the per-run errors are drawn at
construction, the per-step ones as it advances, always the same number of draws whatever the
`scale`, so one seed at scale 2 drifts along the same path as at scale 1, twice as far.
docs/hil.md ("Odometry and its drift model") has the defaults and where each comes from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import validation
from controller.errors import UserInputError
from controller.geometry import wrap_angle
from controller.perception.readings import OdomReading

Pose = tuple[float, float, float]        # x, y (m), yaw (rad)
ORIGIN: Pose = (0.0, 0.0, 0.0)
MAX_DRIFT_SCALE = 100.0      # 100 x Kobuki's drift is already no odometry at all


def compose(a: Pose, b: Pose) -> Pose:
    """a ⊕ b: the pose b, given in a's frame, in the frame a is given in."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])


def relative(a: Pose, b: Pose) -> Pose:
    """a⁻¹ ⊕ b: the pose b in a's frame (the motion from a to b, seen from a)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])


@dataclass(frozen=True)
class OdomDriftConfig:
    """The drift of a Kobuki-class base's odometry, each sigma at `scale` 1.

    Per-run errors are drawn once (the same robot all run long); the others every step.
    """

    # Multiplies every sigma: 0 = exact odometry (the true pose relative to the start), 2 = twice
    # the drift (`mmqn hil --odom-drift`).
    scale: float = 1.0
    # Per run, the distance's scale error: UMBmark (Borenstein & Feng 1996) measured 1-2 %
    # systematic odometry error on uncalibrated differential-drive bases, most of it the wheel
    # diameters; the lower end for a factory-built Kobuki (11.7 encoder ticks per mm: the
    # 0.085 mm tick is 100 times finer than this and not modelled).
    distance_scale_sigma: float = 0.01
    # Random slip: the distance's scale wanders with the floor (a seam, a rug, a wet patch), sigma
    # 2 % of the distance driven with a 1 m correlation length (an Ornstein-Uhlenbeck process in
    # distance). Over a few centimetres it is 2 % of each step's distance; over D >> 1 m it adds
    # up as a random walk, sigma 0.02 * sqrt(2 * D * 1 m) (28 cm after 100 m). UMBmark's
    # non-systematic errors on a smooth floor are of the systematic ones' order. In distance,
    # not per step, so the drift does not depend on how often the driver integrates (5 Hz
    # lockstep, 50 Hz real time) and the published velocity is 2 % noisy, not more.
    slip_sigma: float = 0.02
    slip_correlation_m: float = 1.0
    # Per run, the gyro's residual bias after the start-up calibration, deg/min: the ST
    # L3G4200D's zero-rate level moves 0.03 deg/s per deg C (datasheet); 0.3 deg C of warming
    # after the calibration leaves 0.009 deg/s = 0.5 deg/min.
    gyro_bias_sigma_deg_per_min: float = 0.5
    # The gyro's rate noise density, deg/s/sqrt(Hz): the L3G4200D's datasheet figure; integrated,
    # an angle random walk of 0.03 deg/sqrt(s) (1.8 deg after an hour).
    gyro_noise_density: float = 0.03
    # Per run, the gyro's scale error: the L3G4200D's sensitivity moves +-2 % over its
    # temperature range (datasheet) and Kobuki's is calibrated at the factory (its 110 deg/s
    # single-axis gyro); 0.5 % is 1.8 deg per full turn, an assumption inside that range.
    yaw_scale_sigma: float = 0.005

    def __post_init__(self) -> None:
        validation.positive(self, "slip_correlation_m", error=UserInputError)
        validation.non_negative(self, "scale", "distance_scale_sigma", "slip_sigma",
                                "gyro_bias_sigma_deg_per_min", "gyro_noise_density", "yaw_scale_sigma",
                                error=UserInputError)
        if self.scale > MAX_DRIFT_SCALE:
            validation.fail(self, "scale", f"a factor in [0, {MAX_DRIFT_SCALE:g}]", UserInputError)

    @property
    def exact(self) -> bool:
        return self.scale == 0.0


@dataclass(frozen=True)
class Measured:
    """One step as the driver measured it: the motion in the robot's frame at the step's start,
    and the velocity it publishes (the motion over the step's time)."""

    dx: float
    dy: float
    dyaw: float
    linear: float
    angular: float


class OdomDrift:
    """The driver's integrator: true poses in (map frame), the drifted odom-frame pose out.

    `origin` is the map pose of the odom frame's origin (the start pose, or the pose at the
    last `reset`); with scale 0, `origin ⊕ pose` is the true pose.
    """

    def __init__(self, config: OdomDriftConfig, start: Pose, t: float, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        z = rng.standard_normal(4)
        k = config.scale
        self.distance_error = k * config.distance_scale_sigma * float(z[0])
        self.gyro_bias = k * math.radians(config.gyro_bias_sigma_deg_per_min / 60.0) * float(z[1])   # rad/s
        self.yaw_error = k * config.yaw_scale_sigma * float(z[2])
        self.slip = k * config.slip_sigma * float(z[3])     # the slip now, a fraction (stationary start)
        self.origin: Pose = start
        self.pose: Pose = ORIGIN
        self.linear = 0.0
        self.angular = 0.0
        self.distance = 0.0           # the true distance driven, m
        self.resets = 0
        self._true: Pose = start
        self._t = t

    def measure(self, step: Pose, dt: float) -> Measured:
        """The true step (the motion in the robot's frame over dt seconds) as measured."""
        c = self.config
        dx, dy, dyaw = step
        d = math.hypot(dx, dy)
        z_slip, z_gyro = (float(v) for v in self.rng.standard_normal(2))
        factor = 1.0 + self.distance_error + self.slip
        # the slip for the next step: its exact Ornstein-Uhlenbeck transition over d metres
        keep = math.exp(-d / c.slip_correlation_m)
        self.slip = self.slip * keep + c.scale * c.slip_sigma * math.sqrt(1.0 - keep * keep) * z_slip
        noise = c.scale * math.radians(c.gyro_noise_density) * math.sqrt(dt) * z_gyro
        measured_yaw = dyaw * (1.0 + self.yaw_error) + self.gyro_bias * dt + noise
        return Measured(factor * dx, factor * dy, measured_yaw, factor * dx / dt, measured_yaw / dt)

    def advance(self, t: float, true_pose: Pose) -> Pose:
        """Integrate the motion from the previous true pose to this one, at sim time t; the
        odom-frame pose now. A call at the same time changes nothing."""
        dt = t - self._t
        if dt <= 0.0:
            return self.pose
        step = relative(self._true, true_pose)
        m = self.measure(step, dt)
        self.pose = compose(self.pose, (m.dx, m.dy, m.dyaw))
        self.linear, self.angular = m.linear, m.angular
        self.distance += math.hypot(step[0], step[1])
        self._true, self._t = true_pose, t
        return self.pose

    def reset(self) -> None:
        """The driver restarts: the odom frame begins again at the robot's pose now (the last
        true pose advanced to). The per-run errors stay: the same wheels, the same gyro."""
        self.origin = self._true
        self.pose = ORIGIN
        self.resets += 1

    def jump(self, metres: float) -> None:
        """The integrated pose moves `metres` sideways (+ = the robot's left, REP 103) at once,
        and integrates on from there: a glitch no wheel could make."""
        self.pose = compose(self.pose, (0.0, metres, 0.0))

    def reading(self, t: float, true_pose: Pose) -> OdomReading:
        """advance() to `true_pose` at sim time t, as the core's odometry reading stamped t: what
        the in-process harnesses (mmqn eval --long-run, mmqn adapt) give a model with a place input."""
        x, y, yaw = self.advance(t, true_pose)
        return OdomReading(x, y, yaw, self.linear, self.angular, t)

    def in_map(self, pose: Pose | None = None) -> Pose:
        """An odom-frame pose (default: the current one) in the map frame, through the origin."""
        return compose(self.origin, self.pose if pose is None else pose)
