"""Autonomous docking (DOCKING) and undocking (UNDOCKING) as small pure state machines.

The dock pose comes in the robot frame (x forward, y left, REP 103): (x, y) is the centre
of the dock's front face and yaw its outward normal, as `detected_dock_pose` gives it. The
robot is docked when its centre is `robot_radius` out from the face along the normal,
facing the face (heading normal + pi). One attempt:

  APPROACH  drive to the staging pose, `staging_distance` out from the docked pose along the
            normal (the regular shield on: nothing near is the dock yet);
  ALIGN     turn in place to face the dock along its normal;
  DRIVE_IN  straight in at `dock_speed`, steering onto the dock's axis; the shield still
            vetoes anything nearer than the dock (`dock_clear`), only the dock may be touched;
  CONTACT   at the face (by the estimate, or the bumper): creep for `contact_timeout_s`
            while BatteryState must confirm charging (the mission modes then leave DOCKING);
  BACK_OFF  no charging, a drift off the axis, something in the way or a phase timeout:
            reverse to the staging distance, then the next attempt, `attempts` in all;
  FAILED    the attempts are spent: the mission modes call a human.

Between detections the estimate is carried by dead reckoning of the commands driven (the
dock leaves a depth camera's view and its 0.5 m minimum range in the last half metre), so a
detection is needed to start, not to finish. Pure: time, detections and the readings come
in, nothing here reads a clock or keeps a reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import NamedTuple

import numpy as np

from controller import validation
from controller.actions import LEFT
from controller.geometry import wrap_angle
from controller.mission.dock_pose import DockPose, blend, dead_reckon
from controller.safety.shield import ShieldConfig, ahead_blocked

DETOUR_S = 1.5    # APPROACH: straight on this long after turning clear of an edge kept beside the body


class Phase(str, Enum):
    APPROACH = "approach"
    ALIGN = "align"
    DRIVE_IN = "drive_in"
    CONTACT = "contact"
    BACK_OFF = "back_off"
    FAILED = "failed"


# Phases in which the dock is expected out of the detector's view: the estimate is held.
BLIND_PHASES = (Phase.DRIVE_IN, Phase.CONTACT, Phase.BACK_OFF)
# Phases that may lose sight of it for a while: turning toward a staging pose seen at an
# angle puts the dock out of a 58 deg camera's view; dead reckoning holds for `hold_s`.
TURNING_PHASES = (Phase.APPROACH, Phase.ALIGN)


@dataclass(frozen=True)
class DockingConfig:
    """No defaults: controller.core.config.ControllerConfig holds them (its dock_* fields, same
    meaning) and builds this with docking_config()."""
    robot_radius: float                   # m, centre to bumper
    staging_distance: float               # m, docked pose to staging pose along the dock's normal
    staging_tolerance: float              # m: close enough to the staging point to align
    align_tolerance_deg: float            # heading error at which DRIVE_IN starts
    lateral_tolerance: float              # m off the dock's axis in the last `lookahead`: back off and retry
    heading_tolerance_deg: float          # heading error in the last `lookahead`: back off and retry
    approach_speed: float                 # m/s to the staging pose
    dock_speed: float                     # m/s, the final approach
    contact_speed: float                  # m/s, creeping at the face while charging is confirmed
    backoff_speed: float                  # m/s reverse
    turn_gain: float                      # rad/s per rad of bearing error
    max_turn: float                       # rad/s
    min_turn: float                       # rad/s: below this a differential base stalls
    lookahead: float                      # m along the axis the drive-in steers toward
    contact_timeout_s: float              # at the face without charging: this attempt failed
    phase_timeout_s: float                # any one phase longer than this: this attempt failed
    blocked_timeout_s: float              # something between robot and dock this long: failed
    attempts: int                         # tries before FAILED (HUMAN_ASSIST)
    hold_s: float                         # dead reckoning trusted this long in APPROACH/ALIGN
    fresh_s: float                        # DRIVE_IN starts only on a detection this recent
    detection_weight: float               # a new detection's weight against the carried estimate
    dock_margin: float                    # m: readings this much nearer than the dock are obstacles
    ir_min_range: float                   # m: an IR -Inf (too close) is the dock only this near
    undock_distance: float                # m reversed off the dock before turning away
    undock_turn_rad: float                # then turn away this far
    pursuit_lateral_factor: float         # DRIVE_IN before the last `lookahead`: lateral limit is
    #                                       lateral_tolerance + this x staging_tolerance (pursuit converging)
    pursuit_heading_deg: float            # DRIVE_IN before the last `lookahead`: heading limit
    staged_short_factor: float            # APPROACH blocked within this x staging_tolerance: align there
    passed_factor: float                  # APPROACH within this x staging_tolerance with the staging
    passed_bearing_deg: float             # point more than this off the heading: passed it, align
    approach_turn_deg: float              # APPROACH turns in place while the staging point is this far off
    pursuit_min_distance: float           # m: a pursuit point this near steers along the axis instead

    def __post_init__(self) -> None:
        validation.positive(self, "robot_radius", "staging_distance", "staging_tolerance", "align_tolerance_deg",
                            "lateral_tolerance", "heading_tolerance_deg", "approach_speed", "dock_speed",
                            "contact_speed", "backoff_speed", "turn_gain", "max_turn", "min_turn", "lookahead",
                            "contact_timeout_s", "phase_timeout_s", "blocked_timeout_s", "dock_margin", "hold_s",
                            "fresh_s", "ir_min_range", "undock_distance", "undock_turn_rad", "pursuit_heading_deg",
                            "passed_bearing_deg", "approach_turn_deg", "pursuit_min_distance",
                            error=ValueError, qualified=False)
        validation.non_negative(self, "pursuit_lateral_factor", "staged_short_factor", "passed_factor",
                                error=ValueError, qualified=False)
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int) or not 1 <= self.attempts <= 20:
            raise ValueError(f"dock_attempts = {self.attempts!r}: expected an integer in [1, 20]")
        if not 0.0 < self.detection_weight <= 1.0:
            raise ValueError(f"detection_weight = {self.detection_weight!r}: expected a weight in (0, 1]")
        if self.min_turn >= self.max_turn:
            raise ValueError(f"min_turn = {self.min_turn!r}: expected < max_turn ({self.max_turn!r})")
        if self.staging_tolerance >= self.staging_distance:
            raise ValueError(f"staging_tolerance = {self.staging_tolerance!r}: expected < staging_distance "
                             f"({self.staging_distance!r})")

    def undock_times(self, angular_speed: float) -> tuple[float, float]:
        """(seconds reversing, seconds turning) of UNDOCKING."""
        return self.undock_distance / self.backoff_speed, self.undock_turn_rad / angular_speed


class Surroundings(NamedTuple):
    """The shield's inputs this step (controller/safety/shield.py), for the dock exception."""
    ranges: np.ndarray            # fused perception vector, metres
    unknown: np.ndarray           # per column: no information
    ir_centre: float              # REP 117
    ir_valid: bool                # not NaN
    depth_return_ahead: bool      # the newest depth frame has a valid return ahead
    beside: tuple[int, str] | None = None   # the near-field memory's (turn, why): something kept in a
                                            # forward step's path that no sensor sees now (shield.shield)


@dataclass(frozen=True)
class DockingState:
    phase: Phase
    attempt: int                  # 1-based
    phase_since: float
    time: float                   # of the last step
    estimate: DockPose | None     # carried between detections
    seen_at: float                # stamp of the last detection used
    driven: tuple[float, float] = (0.0, 0.0)   # the last command, for dead reckoning
    blocked_since: float | None = None
    failures: tuple[str, ...] = ()              # why each attempt failed
    detour_until: float = -math.inf             # APPROACH: straight on till then, round an edge kept beside


class DockCommand(NamedTuple):
    linear: float
    angular: float
    reason: str
    vetoed: bool = False


def begin(previous: DockingState | None, now: float, cfg: DockingConfig) -> DockingState:
    """A DOCKING mode entry: the first attempt of a mission, or the next after the dock was
    lost (an interrupted attempt counts: the attempts bound the whole mission)."""
    if previous is None:
        return DockingState(Phase.APPROACH, 1, now, now, None, -math.inf)
    failures = previous.failures if previous.phase in (Phase.BACK_OFF, Phase.FAILED) else (
        *previous.failures, f"attempt {previous.attempt}: dock lost in {previous.phase.value}")
    return _next_attempt(replace(previous, failures=failures, time=now, estimate=None, driven=(0.0, 0.0)), now, cfg)


def holds_estimate(state: DockingState | None, now: float, cfg: DockingConfig) -> bool:
    """The dock may be out of view without being lost: in the blind final phases, and for
    `hold_s` after the last detection while turning toward the staging pose."""
    if state is None or state.estimate is None:
        return False
    return state.phase in BLIND_PHASES or (state.phase in TURNING_PHASES and now - state.seen_at <= cfg.hold_s)


def failed(state: DockingState | None) -> bool:
    return state is not None and state.phase is Phase.FAILED


# -- geometry ------------------------------------------------------------------------------------


def axis_errors(pose: DockPose, cfg: DockingConfig) -> tuple[float, float, float]:
    """(distance left along the axis to the docked pose, lateral offset from the axis (+ = the
    robot is left of it, seen from the dock), heading error (+ = the dock's axis is to the left))."""
    nx, ny = math.cos(pose.yaw), math.sin(pose.yaw)
    ox, oy = -pose.x, -pose.y                   # the robot centre relative to the face centre
    along = ox * nx + oy * ny - cfg.robot_radius
    lateral = nx * oy - ny * ox
    heading = wrap_angle(pose.yaw + math.pi)
    return along, lateral, heading


def staging_point(pose: DockPose, cfg: DockingConfig) -> tuple[float, float]:
    out = cfg.robot_radius + cfg.staging_distance
    return pose.x + out * math.cos(pose.yaw), pose.y + out * math.sin(pose.yaw)


def _turn(error: float, cfg: DockingConfig) -> float:
    rate = max(-cfg.max_turn, min(cfg.max_turn, cfg.turn_gain * error))
    if rate != 0.0 and abs(rate) < cfg.min_turn:
        rate = math.copysign(cfg.min_turn, rate)
    return rate


# -- the dock exception to the shield ------------------------------------------------------------


def dock_clear(pose: DockPose, seen: Surroundings, shield: ShieldConfig, cfg: DockingConfig) -> str | None:
    """Why driving in is unsafe now, or None. The dock itself must be touched, so the regular
    stop distance cannot hold; everything the sensors see nearer than the dock (less a margin
    for the estimate's error and the camera sitting behind the bumper) is still an obstacle.

    The dock is 0.3 m wide and at most 0.5 m away in this phase: it fills the centre IR's beam
    and the ahead columns, so a reading there at the dock's range is the dock. The wall behind
    it is farther still. The depth camera sees nothing nearer than 0.5 m, so an empty ahead
    band is expected here, as long as the centre IR measures the dock.
    """
    along = axis_errors(pose, cfg)[0]
    expected = max(0.0, along)                        # bumper to dock face, metres
    nearest = expected - cfg.dock_margin
    c0, c1 = shield.ahead_columns
    band = seen.ranges[c0:c1][~seen.unknown[c0:c1]]
    if band.size and float(band.min()) < nearest:
        return f"obstacle {float(band.min()):.2f} m ahead, nearer than the dock ({expected:.2f} m)"
    ir = seen.ir_centre
    if not seen.ir_valid:
        return None if seen.depth_return_ahead else "ahead unmeasured: no depth return and no valid IR"
    if ir == -math.inf:
        return None if nearest < cfg.ir_min_range else f"IR too close, the dock is {expected:.2f} m away"
    if math.isfinite(ir) and ir < nearest:
        return f"obstacle {ir:.2f} m ahead (IR), nearer than the dock ({expected:.2f} m)"
    return None


# -- the state machine ---------------------------------------------------------------------------


def docking_step(state: DockingState, detection: DockPose | None, seen: Surroundings | None, bumper: bool,
                 now: float, shield: ShieldConfig, cfg: DockingConfig) -> tuple[DockingState, DockCommand]:
    """One control period of DOCKING: the new state and the wheels' command.

    `detection`: a new dock detection this step, or None. `seen`: the shield's inputs (None on a
    sensor fault, when the mission modes stop the robot anyway)."""
    dt = max(0.0, now - state.time)
    estimate = state.estimate
    if estimate is not None and dt > 0.0:
        estimate = dead_reckon(estimate, *state.driven, dt)
    if detection is not None:
        estimate = detection if estimate is None else blend(estimate, detection, cfg.detection_weight)
    state = replace(state, time=now, estimate=estimate, seen_at=now if detection is not None else state.seen_at)
    if state.phase is Phase.FAILED:
        return _out(state, DockCommand(0.0, 0.0, "docking failed: attempts exhausted"))
    if estimate is None or not all(map(math.isfinite, estimate)):
        return _out(state, DockCommand(0.0, 0.0, "docking: waiting for a dock pose"))
    if now - state.phase_since > cfg.phase_timeout_s and state.phase is not Phase.BACK_OFF:
        return _fail(state, now, f"{state.phase.value} took over {cfg.phase_timeout_s:g} s", cfg)
    along, lateral, heading = axis_errors(estimate, cfg)
    phase = state.phase
    if phase is Phase.APPROACH:
        return _approach(state, estimate, seen, now, shield, cfg)
    if phase is Phase.ALIGN:
        # Face the drive-in's pursuit point, not the axis: the staging pose may be a few cm off it.
        # Drive in only on a recent detection: it corrects what dead reckoning drifted.
        error = pursuit_bearing(estimate, along, cfg)
        if abs(error) <= math.radians(cfg.align_tolerance_deg):
            if now - state.seen_at <= cfg.fresh_s:
                return _enter(state, Phase.DRIVE_IN, now, DockCommand(0.0, 0.0, "docking: aligned"))
            return _out(state, DockCommand(0.0, 0.0, "docking: aligned, waiting for a detection"))
        return _out(state, DockCommand(0.0, _turn(error, cfg), "docking: align"))
    if phase is Phase.DRIVE_IN:
        if bumper or along <= 0.0:
            return _enter(state, Phase.CONTACT, now, DockCommand(cfg.contact_speed, 0.0, "docking: at the dock"))
        # Tight near the face (the contacts' tolerance), looser while pursuit still converges.
        near = along < cfg.lookahead
        lateral_limit = (cfg.lateral_tolerance if near else
                         cfg.lateral_tolerance + cfg.pursuit_lateral_factor * cfg.staging_tolerance)
        heading_limit = math.radians(cfg.heading_tolerance_deg if near else cfg.pursuit_heading_deg)
        if abs(lateral) > lateral_limit or abs(heading) > heading_limit:
            return _fail(state, now, f"off the axis ({lateral:+.3f} m, {math.degrees(heading):+.1f} deg)", cfg)
        problem = None if seen is None else dock_clear(estimate, seen, shield, cfg)
        if problem is not None:
            return _blocked(state, now, problem, cfg)
        angular = max(-cfg.max_turn, min(cfg.max_turn, cfg.turn_gain * pursuit_bearing(estimate, along, cfg)))
        return _out(replace(state, blocked_since=None), DockCommand(cfg.dock_speed, angular, "docking: drive in"))
    if phase is Phase.CONTACT:
        if now - state.phase_since > cfg.contact_timeout_s:
            return _fail(state, now, f"no charging {cfg.contact_timeout_s:g} s after reaching the dock", cfg)
        # Creep: the estimate may stop a centimetre short of the contacts; the base stalls at the face.
        return _out(state, DockCommand(0.0 if bumper else cfg.contact_speed, 0.0, "docking: waiting for charging"))
    if phase is Phase.BACK_OFF:
        # Blind in reverse: never farther than the staging distance, the way the robot came.
        if along >= cfg.staging_distance or now - state.phase_since >= cfg.staging_distance / cfg.backoff_speed:
            return _out(_next_attempt(state, now, cfg), DockCommand(0.0, 0.0, "docking: retry"))
        return _out(state, DockCommand(-cfg.backoff_speed, 0.0, f"docking: backing off ({state.failures[-1]})"))
    raise AssertionError(phase)


def _approach(state: DockingState, estimate: DockPose, seen: Surroundings | None, now: float,
              shield: ShieldConfig, cfg: DockingConfig) -> tuple[DockingState, DockCommand]:
    sx, sy = staging_point(estimate, cfg)
    distance = math.hypot(sx, sy)
    if distance <= cfg.staging_tolerance:
        return _enter(state, Phase.ALIGN, now, DockCommand(0.0, 0.0, "docking: at the staging pose"))
    bearing = math.atan2(sy, sx)
    if distance <= cfg.passed_factor * cfg.staging_tolerance and abs(bearing) > math.radians(cfg.passed_bearing_deg):
        return _enter(state, Phase.ALIGN, now, DockCommand(0.0, 0.0, "docking: at the staging pose (passed it)"))
    if abs(bearing) > math.radians(cfg.approach_turn_deg):
        return _out(state, DockCommand(0.0, _turn(bearing, cfg), "docking: turn to the staging pose"))
    linear = min(cfg.approach_speed, distance)       # slow down over the last metres
    angular = max(-cfg.max_turn, min(cfg.max_turn, cfg.turn_gain * bearing))
    if seen is not None:
        problem = ahead_blocked(seen.ranges, seen.unknown, seen.ir_centre, seen.ir_valid, shield,
                                seen.depth_return_ahead)
        if problem is not None and distance <= cfg.staged_short_factor * cfg.staging_tolerance:
            # A staging pose near a corner: close enough, the drive-in's pursuit takes up the offset.
            return _enter(state, Phase.ALIGN, now, DockCommand(0.0, 0.0, f"docking: staged short ({problem})"))
        if problem is not None:
            return _blocked(state, now, problem, cfg, angular)
        if seen.beside is not None:
            # An edge beside the body that the camera no longer sees (a pillar's corner the
            # straight line to the staging pose grazes): turn in place the way that clears it,
            # then drive straight on for DETOUR_S before steering for the staging pose again.
            turn = cfg.max_turn if seen.beside[0] == LEFT else -cfg.max_turn
            state, command = _blocked(state, now, seen.beside[1], cfg, turn)
            return replace(state, detour_until=now + DETOUR_S), command
        if now < state.detour_until:
            return _out(replace(state, blocked_since=None),
                        DockCommand(linear, 0.0, "docking: approach, round an edge kept beside the body"))
    return _out(replace(state, blocked_since=None), DockCommand(linear, angular, "docking: approach"))


def pursuit_bearing(pose: DockPose, along: float, cfg: DockingConfig) -> float:
    """Bearing of the point on the dock's axis `lookahead` nearer the dock than the robot (pure
    pursuit onto the axis); within the last `lookahead`, the docked pose itself, and the axis's
    direction once that is nearer than `pursuit_min_distance` (a bearing to a point that close is noise)."""
    ahead = cfg.robot_radius + max(0.0, along - cfg.lookahead)
    tx, ty = pose.x + ahead * math.cos(pose.yaw), pose.y + ahead * math.sin(pose.yaw)
    return math.atan2(ty, tx) if math.hypot(tx, ty) > cfg.pursuit_min_distance else wrap_angle(pose.yaw + math.pi)


def _blocked(state: DockingState, now: float, problem: str, cfg: DockingConfig,
             angular: float = 0.0) -> tuple[DockingState, DockCommand]:
    since = now if state.blocked_since is None else state.blocked_since
    if now - since > cfg.blocked_timeout_s:
        return _fail(state, now, f"blocked: {problem}", cfg)
    return _out(replace(state, blocked_since=since), DockCommand(0.0, angular, f"docking shield: {problem}", True))


def _fail(state: DockingState, now: float, why: str, cfg: DockingConfig) -> tuple[DockingState, DockCommand]:
    state = replace(state, failures=(*state.failures, f"attempt {state.attempt}: {why}"), blocked_since=None)
    return _enter(state, Phase.BACK_OFF, now, DockCommand(-cfg.backoff_speed, 0.0, f"docking: backing off ({why})"))


def _next_attempt(state: DockingState, now: float, cfg: DockingConfig) -> DockingState:
    if state.attempt >= cfg.attempts:
        return replace(state, phase=Phase.FAILED, phase_since=now)
    return replace(state, phase=Phase.APPROACH, attempt=state.attempt + 1, phase_since=now, blocked_since=None)


def _enter(state: DockingState, phase: Phase, now: float, command: DockCommand
           ) -> tuple[DockingState, DockCommand]:
    return _out(replace(state, phase=phase, phase_since=now), command)


def _out(state: DockingState, command: DockCommand) -> tuple[DockingState, DockCommand]:
    return replace(state, driven=(command.linear, command.angular)), command


# -- undocking -------------------------------------------------------------------------------------


def undock_command(elapsed: float, cfg: DockingConfig, angular_speed: float) -> DockCommand:
    """UNDOCKING: reverse straight off the contacts (the way in is known free; there is no rear
    sensor), then turn away in place (a round base sweeps nothing new when it turns)."""
    back_s, turn_s = cfg.undock_times(angular_speed)
    if elapsed < back_s:
        return DockCommand(-cfg.backoff_speed, 0.0, "undocking: back off")
    if elapsed < back_s + turn_s:
        return DockCommand(0.0, angular_speed, "undocking: turn away")
    return DockCommand(0.0, 0.0, "undocking: done")
