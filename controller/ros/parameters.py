"""The controller node's ROS parameters (docs/ros.md): names, defaults, descriptions, checks.

Free of rclpy so that `mmqn run`'s flags and the node share one table. A value is checked
twice over: its type here (an integer is a fine double; a bool is not a number), then the
whole set by building a ControllerConfig, whose errors name the parameter (its fields are
the parameter names). Parameters the model is built around are fixed once the node runs.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller import validation
from controller.core.config import DOCK_TOLERANCES, ControllerConfig
from controller.core.controller import Controller
from controller.errors import UserInputError
from controller.mission.modes import Mode
from controller.policy.contract import declared_metadata
from controller.policy.place_input import PlaceInput

NODE_NAME = "mmqn_controller"   # its parameters sit under this name in params/controller.yaml
_DEFAULTS = ControllerConfig()


def default_model_path() -> Path:
    """The shipped model, found from the package, not the working directory."""
    return Path(__file__).resolve().parents[2] / "models" / "mmqn.onnx"


@dataclass(frozen=True)
class Bounds:
    """A closed range [low, high]; None = unbounded on that side; `above` makes low exclusive."""
    low: float | None = None
    high: float | None = None
    above: bool = False

    def holds(self, value: float) -> bool:
        low_ok = self.low is None or (value > self.low if self.above else value >= self.low)
        return low_ok and (self.high is None or value <= self.high)

    def text(self, kind: type) -> str:
        noun = "an integer" if kind is int else "a number"
        if self.low is not None and self.high is not None:
            return f"{noun} in {'(' if self.above else '['}{self.low:g}, {self.high:g}]"
        if self.low is not None:
            return f"{noun} {'>' if self.above else '>='} {self.low:g}"
        return f"{noun} <= {self.high:g}"


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: bool | int | float | str
    description: str
    fixed: bool = False        # refused on set once the node runs
    bounds: Bounds | None = None   # checked with the type, named in the description

    @property
    def kind(self) -> type:
        return type(self.default)

    @property
    def expected(self) -> str:
        return {bool: "a bool", int: "an integer", float: "a number (double)", str: "a string"}[self.kind]


def _docking(name: str, description: str, bounds: Bounds, fixed: bool = False) -> ParamSpec:
    """A docking parameter: ControllerConfig's default, its range appended to the description
    (so `ros2 param describe` and `mmqn run --help` state it)."""
    default = getattr(_DEFAULTS, name)
    return ParamSpec(name, default, f"{description}; {bounds.text(type(default))}", fixed=fixed, bounds=bounds)


def _tolerance(name: str, description: str) -> ParamSpec:
    low, high, above = DOCK_TOLERANCES[name]
    return _docking(name, description, Bounds(low, high, above))


_POSITIVE = Bounds(0.0, above=True)
# The fixed docking tolerances the descriptions below refer to, as ControllerConfig has them.
_LOOKAHEAD = f"{_DEFAULTS.dock_lookahead:g} m"
_LATERAL = f"{_DEFAULTS.dock_lateral_tolerance * 100:g} cm"
_HEADING = f"{_DEFAULTS.dock_heading_tolerance_deg:g} deg"
_STAGING_TOL = f"{_DEFAULTS.dock_staging_tolerance * 100:g} cm"
# docs/docking.md has the mission these set. Ranges: what DockingConfig and ModeConfig accept,
# plus limits that keep a typo from sending the robot off (a 2 m staging pose is beyond the
# detector's view of a Kobuki dock; 1 m/s is four times the exploring speed).
DOCKING_PARAMS: tuple[ParamSpec, ...] = (
    _docking("battery_critical", "battery fraction below which SEEKING_DOCK stops and calls a human "
             "(HUMAN_ASSIST); 0 = never; must stay below battery_low", Bounds(0.0, 1.0)),
    _docking("seek_timeout_s", "seconds of SEEKING_DOCK without the dock in view before HUMAN_ASSIST", _POSITIVE),
    _docking("seek_epsilon", "share of random actions while seeking the dock (the shield stays on; no learning)",
             Bounds(0.0, 1.0)),
    _docking("seek_scan_period_s", "seconds between full turns in place while seeking the dock, the first when the "
             "seek starts; 0 = never; more than one turn (2 pi / angular_speed)", Bounds(0.0, 3600.0)),
    _docking("docking_timeout_s", "seconds in DOCKING, all attempts together, before HUMAN_ASSIST", _POSITIVE),
    _docking("dock_attempts", "drive-in attempts before HUMAN_ASSIST", Bounds(1, 20)),
    _docking("dock_contact_timeout_s", "seconds at the dock face without charging before the attempt fails",
             _POSITIVE),
    _docking("dock_staging_distance", "metres out from the docked pose along the dock's normal where the "
             "approach stops and aligns", Bounds(0.1, 2.0)),
    _docking("dock_speed", "m/s of the final drive onto the dock", Bounds(0.0, 1.0, above=True)),
    _docking("dock_turn_gain", "rad/s of turn per rad of bearing error while docking", Bounds(0.0, 10.0, above=True)),
    _docking("undock_distance", "metres reversed off the dock before turning away", Bounds(0.0, 2.0, above=True)),
    _docking("backoff_speed", "m/s reversing: after a bumper contact, a failed docking attempt and undocking",
             Bounds(0.0, 1.0, above=True)),
    # The docking state machine's tolerances (bare numbers in docking.py before; ranges from
    # controller/core/config.py's DOCK_TOLERANCES, which ControllerConfig checks too).
    _tolerance("dock_pursuit_lateral_factor", f"DRIVE_IN while farther than the {_LOOKAHEAD} look-ahead from the "
               f"docked pose: an attempt fails off the dock's axis by more than {_LATERAL} (the limit in the last "
               f"{_LOOKAHEAD}) plus this times the {_STAGING_TOL} staging tolerance (the pursuit still converges)"),
    _tolerance("dock_pursuit_heading_deg", f"DRIVE_IN while farther than the {_LOOKAHEAD} look-ahead: degrees of "
               f"heading error off the dock's axis at which an attempt fails ({_HEADING} in the last {_LOOKAHEAD})"),
    _tolerance("dock_staged_short_factor", f"APPROACH blocked by the shield within this times the {_STAGING_TOL} "
               "staging tolerance of the staging pose (a staging pose near a corner): align there"),
    _tolerance("dock_passed_factor", f"APPROACH within this times the {_STAGING_TOL} staging tolerance of the "
               "staging pose, with it more than dock_passed_bearing_deg off the heading: passed it, align there"),
    _tolerance("dock_passed_bearing_deg", "degrees off the heading at which a staging pose within "
               "dock_passed_factor times the staging tolerance counts as passed"),
    _tolerance("dock_approach_turn_deg", "APPROACH turns in place toward the staging pose while its bearing "
               "exceeds this many degrees, and drives toward it within"),
    _tolerance("dock_pursuit_min_distance", "metres: a drive-in pursuit point nearer than this steers along the "
               "dock's axis instead (a bearing to a point that close is noise)"),
    # The base's geometry: the docked pose and the dock exception are built from it.
    _docking("robot_radius", "metres from the base's centre to its bumper (Kobuki 0.175)",
             Bounds(0.05, 0.5, above=True), fixed=True),
)

_MODEL_BOUND = "; must match the model's metadata, fixed once the node runs"
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("model_path", str(default_model_path()), "the ONNX Q-network (docs/design.md §6)" + _MODEL_BOUND,
              fixed=True),
    ParamSpec("control_rate_hz", _DEFAULTS.control_rate_hz,
              "control loop rate in Hz; the memory stack spans memory_frames periods" + _MODEL_BOUND, fixed=True),
    ParamSpec("memory_frames", _DEFAULTS.memory_frames, "short-term memory size n (0, 3, 5, 8 or 16)" + _MODEL_BOUND,
              fixed=True),
    ParamSpec("linear_speed", _DEFAULTS.linear_speed, "forward speed in m/s" + _MODEL_BOUND, fixed=True),
    ParamSpec("angular_speed", _DEFAULTS.angular_speed, "turn rate in rad/s" + _MODEL_BOUND, fixed=True),
    ParamSpec("learning", _DEFAULTS.learning,
              "learn on the robot (true: epsilon-greedy, transitions into the replay, DQN updates off the control "
              "thread, checked model swaps; docs/online_learning.md) or act greedily (false); "
              "~/pause_learning and ~/resume_learning set it too"),
    ParamSpec("checkpoint_dir", "", "where on-robot checkpoints go (docs/checkpoints.md), made if missing; empty = "
              "none; a file or an unwritable path is refused at start. With "
              "learning on at start-up, the newest intact checkpoint there is resumed", fixed=True),
    ParamSpec("checkpoint_period_s", 300.0, "seconds between checkpoints while learning"),
    ParamSpec("battery_low", _DEFAULTS.battery_low, "battery fraction (0-1) that starts the docking mission"),
    ParamSpec("homing", _DEFAULTS.homing, "SEEKING_DOCK first goes home along the place memory (the odometry trail "
              "from the dock) and LOW_BATTERY also fires when the charge left is what the way home needs; false = "
              "explore for the dock (docs/docking.md, Homing)"),
    ParamSpec("battery_resume", _DEFAULTS.battery_resume, "battery fraction (0-1) that ends charging"),
    ParamSpec("safety_stop_distance", _DEFAULTS.safety_stop_distance,
              "metres: the shield vetoes forward when the fused range ahead is closer"),
    ParamSpec("near_field_memory_s", _DEFAULTS.near_field_memory_s,
              "seconds the shield remembers a close IR or camera return after it leaves every sensor's view, "
              "and vetoes forward into it (docs/controller.md); 0 = off; [0, 10]", bounds=Bounds(0.0, 10.0)),
    ParamSpec("contact_memory_s", _DEFAULTS.contact_memory_s,
              "seconds the shield remembers where the bumper touched and vetoes forward into that place until "
              "the robot has turned clear (docs/controller.md); 0 = off; [0, 300]", bounds=Bounds(0.0, 300.0)),
    ParamSpec("sensor_timeout_s", _DEFAULTS.sensor_timeout_s,
              "a depth, IR or bumper reading older than this stops the robot"),
    ParamSpec("battery_timeout_s", _DEFAULTS.battery_timeout_s,
              "a battery reading older than this counts as unknown (low)"),
    *DOCKING_PARAMS,
)
SPECS: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMS}
_CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(ControllerConfig) if f.name in SPECS)


def coerce(name: str, value: Any) -> bool | int | float | str:
    """The value as its parameter's type, or UserInputError naming parameter, expected and found."""
    spec = SPECS[name]
    ok = {bool: isinstance(value, bool),
          int: isinstance(value, int) and not isinstance(value, bool),
          float: validation.is_number(value),
          str: isinstance(value, str)}[spec.kind]
    if not ok:
        found = "NaN or Inf" if spec.kind is float and isinstance(value, float) else type(value).__name__
        raise UserInputError(f"{name} = {value!r}: expected {spec.expected}, found {found}")
    value = float(value) if spec.kind is float else value
    if spec.bounds is not None and not spec.bounds.holds(value):
        raise UserInputError(f"{name} = {value!r}: expected {spec.bounds.text(spec.kind)}, found {value!r}")
    return value


def config_from_values(values: dict[str, Any], place_input: PlaceInput | None = None) -> ControllerConfig:
    """Parameter values (already coerced) -> the controller's config; errors name the parameter.
    `place_input` is no parameter: it is part of the model, and the node reads it from the model
    file (model_place_input)."""
    period = values.get("checkpoint_period_s", SPECS["checkpoint_period_s"].default)
    if not period > 0:
        raise UserInputError(f"checkpoint_period_s = {period!r}: expected a finite number > 0")
    if values.get("model_path", "x") == "":
        raise UserInputError("model_path = '': expected the path of an ONNX model file")
    return ControllerConfig(**{name: values[name] for name in _CONFIG_FIELDS if name in values},
                            place_input=place_input)


def model_place_input(path: str) -> PlaceInput | None:
    """The place input the model file declares (mmqn.place_input), which the controller then feeds;
    a ModelError naming the file and the key for one this controller cannot feed (an unknown kind).
    memory_frames, by contrast, is a parameter the model must match: the user says what the robot
    remembers, and a model trained for another memory is refused; a place input has no setting of
    the robot's to match (the odometry is there or not), so the model says."""
    return declared_metadata(path).place


def check_change(name: str, value: Any, current: dict[str, Any], started: bool) -> dict[str, Any]:
    """The parameter values after setting `name` to `value`, or UserInputError saying why not."""
    spec = SPECS[name]
    if started and spec.fixed and value != current[name]:
        raise UserInputError(f"{name} = {value!r}: expected {current[name]!r}, the value the node started with "
                             f"({name} is fixed while the node runs; restart it to change it)")
    candidate = {**current, name: coerce(name, value)}
    config_from_values(candidate)
    return candidate


def mission_mode(controller: Controller | None) -> Mode:
    """The mode that decides about learning: a fault's SAFE_STOP returns to the mode it interrupted."""
    if controller is None:
        return Mode.EXPLORING
    state = controller.mode_state
    return state.resume_mode if state.mode is Mode.SAFE_STOP else state.mode


def apply_runtime_config(controller: Controller, config: ControllerConfig) -> None:
    """A running controller adopts a config that differs only in run-time parameters.

    Learning switched on while a mode holds it paused waits for that mode's resume event.
    """
    controller.reconfigure(config)
    if not config.learning or mission_mode(controller) is Mode.EXPLORING:
        controller.learning = config.learning


def nearest_parameter(name: str) -> str:
    """The parameter name most like `name` (a typo's likely intent), among the table's and use_sim_time."""
    names = [spec.name for spec in PARAMS] + ["use_sim_time"]
    return difflib.get_close_matches(name, names, n=1, cutoff=0.0)[0]


def unknown_parameters_line(unknown: list[str]) -> str | None:
    """One warning for parameters given (-p, --params-file) that the node does not have, or None."""
    if not unknown:
        return None
    named = ", ".join(f"{name} (nearest: {nearest_parameter(name)})" for name in sorted(unknown))
    return (f"unknown parameter{'s' if len(unknown) > 1 else ''} ignored: {named}; "
            "`mmqn run --help` and docs/ros.md list the parameters")
