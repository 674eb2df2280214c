"""`Controller.step(readings, now) -> Command`: the whole on-robot decision, pure of I/O.

Fusion, filtering, the memory stack, inference, the shield and the mission modes in
one call, with time and randomness passed in, so a unit test, the gymnasium env, the
HIL node and the robot run it the same way (docs/design.md §2). No threads, no clocks, no I/O.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.actions import FORWARD, LEFT, RIGHT
from controller.core import report, state
from controller.core.command import Command, Drive, StepSample
from controller.core.config import ControllerConfig, ControllerConfigError
from controller.core.place import PlaceKeeper
from controller.core.place_feed import PlaceFeed
from controller.mission import docking
from controller.mission.modes import (
    Event,
    Mode,
    ModeInputs,
    Transition,
    initial_mode_state,
    step_mode,
)
from controller.navigation.homing import Steer
from controller.perception.fusion import Perception
from controller.perception.perceiver import Perceiver
from controller.perception.readings import (
    DockReading,
    Readings,
    Track,
    battery_problem,
    depth_problem,
    dock_problem,
    range_problem,
)
from controller.perception.stack import StateStack
from controller.policy.onnx_policy import (
    DEPLOY_EPSILON,
    EpsilonSchedule,
    QPolicy,
    commit_turn,
    epsilon_greedy,
)
from controller.safety.near_field import NearField
from controller.safety.shield import shield_perceived

_STOP = Drive(0.0, 0.0, None, "stop")
MAX_CARRY_S = 1.0   # the longest gap between steps that dead reckoning from the last command bridges


class Controller:
    def __init__(self, config: ControllerConfig, policy: QPolicy, rng: np.random.Generator, now: float) -> None:
        check_policy_matches(config, policy)
        self.config = config
        self.policy = policy
        self.rng = rng
        self.perceiver = Perceiver(config.perception, config.column_filter, config.range_filter,
                                   config.control_period_s)
        self.stack = StateStack(config.memory_frames, config.perception.columns)
        self.epsilon_schedule = EpsilonSchedule()
        self.learning = config.learning
        self.steps = 0                # policy decisions taken (the ε schedule's clock)
        self.vetoes = 0
        self.collisions = 0
        self.mode_state = initial_mode_state(now)
        self._shield = config.shield_config()
        self._near = NearField(config.near_field_config())   # close returns out of view, for the shield
        self.place = PlaceKeeper(config)       # odometry, the dock, the trail home (controller/core/place.py)
        # The model's place input, fed after the stack (controller/core/place_feed.py); None: frames only.
        self.place_feed = None if config.place_input is None else PlaceFeed(config.place_input)
        self._modes = config.mode_config()
        self._docking_cfg = config.docking_config()
        self._docking: docking.DockingState | None = None   # one mission's attempts (controller/mission/docking.py)
        self._transition: Transition | None = None          # the last one, for diagnostics
        self._velocities = config.action_velocities()
        self._scale = np.float32(policy.metadata.observation_scale)
        sensors = ("depth", "ir", "battery", "dock", "bumper")
        self._tracks: dict[str, Track[Any]] = {name: Track(name) for name in sensors}
        self._perception: Perception | None = None
        self._new_dock: DockReading | None = None   # a detection accepted this step
        self._backoff_until = -math.inf
        self._pressed = False
        self._fault: str | None = None
        self._last: Command | None = None
        self._last_at = now
        self._driven: int | None = None    # the action driven last step, for the turn commitment
        self.sample: StepSample | None = None   # the last step, for online learning

    # Fields the perceiver, stack, filters and action velocities were built from.
    FIXED_FIELDS = ("memory_frames", "place_input", "control_rate_hz", "linear_speed", "angular_speed", "perception",
                    "column_filter", "range_filter")

    def reconfigure(self, config: ControllerConfig) -> None:
        """Adopt new run-time parameters (shield distance, timeouts, battery thresholds, ...);
        the fixed ones must not change, since state was built from them."""
        changed = [name for name in self.FIXED_FIELDS if getattr(config, name) != getattr(self.config, name)]
        if changed:
            raise ControllerConfigError(
                f"{changed[0]} = {getattr(config, changed[0])!r}: expected {getattr(self.config, changed[0])!r} "
                "(fixed while the controller runs)")
        self.config = config
        self._shield = config.shield_config()
        self._near.cfg = config.near_field_config()
        self._modes = config.mode_config()
        self._docking_cfg = config.docking_config()
        self.place.configure(config)

    # -- the step -------------------------------------------------------------------

    def step(self, readings: Readings, now: float) -> Command:
        cfg = self.config
        self._accept(readings, now)
        fault = self._sensor_fault(now)
        q = None
        self._carry_near_field(now)
        if fault is None:
            self._perception = self.perceiver.perception()
            self._near.observe(self.perceiver.ir, self._perception.ranges, cfg.perception.min_range)
            stack = self.stack.push(self._perception.ranges)
            q = (self.policy.scaled_q_values(stack, self._scale) if self.place_feed is None
                 else self.policy.scaled_q_values(stack, self._scale, self.place_feed.step(self.place, now)))
            if not all(map(math.isfinite, q.tolist())):
                fault = "non-finite Q-values"
        battery, charging, mode = self._battery(now), self._charging(now), self.mode_state.mode
        self.place.update(now, mode, battery, charging, self._new_dock)
        inputs = ModeInputs(now=now, battery=battery, charging=charging,
                            dock_visible=self._tracks["dock"].fresh(now, cfg.sensor_timeout_s)
                            and not self.place.defers_docking(), fault=fault,
                            dock_held=docking.holds_estimate(self._docking, now, self._docking_cfg),
                            dock_failed=docking.failed(self._docking), home_charge=self.place.home_charge(),
                            seek_detail=self.place.seek_detail(mode))
        self.mode_state, transition, events = step_mode(self.mode_state, inputs, self._modes)
        if transition is not None:
            self._transition = transition
            self.place.transition(transition)
            if transition.target is Mode.DOCKING:      # the mission's first attempt, or the next
                self._docking = docking.begin(self._docking, now, self._docking_cfg)
            elif transition.target in (Mode.LOW_BATTERY, Mode.CHARGING, Mode.EXPLORING):
                self._docking = None                   # a new mission starts with all its attempts
        for event in events:
            if event is Event.PAUSE_LEARNING:
                self.learning = False
            elif event is Event.RESUME_LEARNING:
                self.learning = self.config.learning
        self._fault = fault
        d = self._drive(now, q, fault)
        mode = self.mode_state.mode
        if not (math.isfinite(d.linear) and math.isfinite(d.angular)):
            d = _STOP._replace(reason="non-finite command")   # never, whatever went wrong upstream
        self._driven = d.action
        self.sample = self._sample(fault, d)
        self._last = Command(d.linear, d.angular, mode, d.action, d.reason, d.vetoed, q, transition, events,
                             d.collision)
        self._last_at = now
        return self._last

    def _carry_near_field(self, now: float) -> None:
        """Move the remembered returns and contacts by what the last command drove since it was given.
        A gap longer than the returns are kept (at least MAX_CARRY_S, so contacts are carried with
        the returns' memory off) or a clock jump: nothing remembered still holds."""
        if self._last is None:
            return
        dt = now - self._last_at
        if not 0.0 <= dt <= max(self._near.cfg.memory_s, MAX_CARRY_S):
            self._near.reset()
        elif dt > 0.0:
            self._near.move(self._last.linear * dt, self._last.angular * dt, dt)
        if 0.0 < dt <= MAX_CARRY_S:
            self.place.carry(self._last.linear, self._last.angular, dt)

    def _sample(self, fault: str | None, d: Drive) -> StepSample:
        if fault is not None:
            return StepSample(None, None, None, None, False, False, False, self.learning)
        assert self._perception is not None
        depth, ir, feed = self._tracks["depth"].held(), self._tracks["ir"].held(), self.place_feed
        return StepSample(self._perception.ranges, d.action, depth.image, ir.ranges, self._pressed, d.collision,
                          d.vetoed, self.learning, None if feed is None else feed.crop,
                          None if feed is None else feed.weight)

    def _drive(self, now: float, q: np.ndarray | None, fault: str | None) -> Drive:
        mode = self.mode_state.mode
        if mode is Mode.SAFE_STOP:
            return _STOP._replace(reason=fault or "safe stop")
        if mode is Mode.HUMAN_ASSIST:
            return _STOP._replace(reason="human assist: waiting for a person to put the robot on its dock")
        if mode in (Mode.LOW_BATTERY, Mode.CHARGING):
            return _STOP._replace(reason=mode.value.lower())
        if mode is Mode.UNDOCKING:
            u = docking.undock_command(now - self.mode_state.entered_at, self._docking_cfg, self.config.angular_speed)
            return Drive(u.linear, u.angular, None, u.reason)
        if mode is Mode.DOCKING:
            return self._dock_drive(now)
        collision = self._bumper_contact(now)
        if now < self._backoff_until:
            return Drive(-self.config.backoff_speed, 0.0, None, "bumper: backing off", collision=collision)
        assert q is not None and self._perception is not None
        if mode is Mode.SEEKING_DOCK:
            steer = self.place.steer(now, self._perception, self._near_points)
            if steer is not None and steer.kind != "policy":
                return self._steer_home(steer, now)
            if steer is None and self._scanning(now):
                return Drive(0.0, self.config.angular_speed, LEFT, "seeking: turning in place to look for the dock")
            if steer is not None:        # homing hands the wheel to the policy (greedy) round an obstacle
                return self._policy_drive(q, 0.0, steer.reason)
        # SEEKING_DOCK: a greedy policy circles its trap (docs/design.md §9); random actions under the shield break it.
        epsilon = self._epsilon() if mode is Mode.EXPLORING else self.config.seek_epsilon
        return self._policy_drive(q, epsilon, "policy")

    def _policy_drive(self, q: np.ndarray, epsilon: float, why: str) -> Drive:
        assert self._perception is not None
        mode = self.mode_state.mode
        chosen = epsilon_greedy(q, epsilon, self.rng)
        if self.config.turn_commitment:
            chosen = commit_turn(chosen, self._driven)
        # The ε schedule's clock: EXPLORING only, so ε resumes after a charge where it paused.
        self.steps += int(mode is Mode.EXPLORING)
        decision = shield_perceived(chosen, self.perceiver, self._perception, self._shield,
                                    self._near.blocking())
        self.vetoes += int(decision.vetoed)
        reason = f"shield: {decision.reason}" if decision.vetoed else why
        linear, angular = self._velocities[decision.action]
        return Drive(linear, angular, decision.action, reason, vetoed=decision.vetoed)

    def _near_points(self) -> np.ndarray:
        """The near-field memory's returns and contacts, robot frame (homing asks when it plans)."""
        return np.concatenate([self._near.points[:, :2], self._near.contacts[:, :2]])

    def _steer_home(self, steer: Steer, now: float) -> Drive:
        """A step of the way home, under the shield: a veto turns toward the freer side and
        hands the next steps to the policy (controller/navigation/homing.py)."""
        assert self._perception is not None
        if steer.kind == "turn":
            return Drive(0.0, steer.angular, LEFT if steer.angular > 0 else RIGHT, steer.reason)
        decision = shield_perceived(FORWARD, self.perceiver, self._perception, self._shield, self._near.blocking())
        if decision.vetoed:
            self.vetoes += 1
            self.place.vetoed(now)
            linear, angular = self._velocities[decision.action]
            return Drive(linear, angular, decision.action, f"shield: {decision.reason}", vetoed=True)
        return Drive(self.config.linear_speed, steer.angular, FORWARD, steer.reason)

    def _scanning(self, now: float) -> bool:
        """SEEKING_DOCK turns a full circle in place when it starts and every seek_scan_period_s:
        a dock anywhere in the room comes into the camera's view (a turn in place is always safe)."""
        period = self.config.seek_scan_period_s
        return period > 0.0 and (now - self.mode_state.entered_at) % period < self.config.seek_scan_s

    # -- sensing ------------------------------------------------------------------

    def _accept(self, readings: Readings, now: float) -> None:
        cfg, tol = self.config, self.config.future_tolerance_s
        p = cfg.perception
        t = self._tracks
        depth = readings.depth
        if depth is not None and t["depth"].offer(depth, now, tol, depth_problem(depth, p.columns, p.rows)):
            self.perceiver.update_depth(depth.image, t["depth"].stamp)
        if readings.ir is not None and t["ir"].offer(readings.ir, now, tol, range_problem(readings.ir)):
            self.perceiver.update_ir(readings.ir.ranges, t["ir"].stamp)
        t["battery"].offer(readings.battery, now, tol,
                           None if readings.battery is None else battery_problem(readings.battery))
        dock_new = t["dock"].offer(readings.dock, now, tol,
                                   None if readings.dock is None else dock_problem(readings.dock))
        self._new_dock = readings.dock if dock_new else None
        t["bumper"].offer(readings.bumper, now, tol, None)
        self.place.accept(readings.odom, now)

    def _sensor_fault(self, now: float) -> str | None:
        timeout = self.config.sensor_timeout_s
        for name in ("depth", "ir"):
            track = self._tracks[name]
            if track.latest is None:
                return f"waiting for {name}"
            if not track.fresh(now, timeout):
                return f"{name} stale ({track.age(now):.2f} s > {timeout} s)"
        bumper = self._tracks["bumper"]
        if bumper.latest is not None and not bumper.fresh(now, timeout):
            return f"bumper stale ({bumper.age(now):.2f} s > {timeout} s)"
        return None

    def _battery(self, now: float) -> float | None:
        track = self._tracks["battery"]
        if not track.fresh(now, self.config.battery_timeout_s):
            return None
        return float(track.held().percentage)

    def _charging(self, now: float) -> bool:
        track = self._tracks["battery"]
        if not track.fresh(now, self.config.battery_timeout_s):
            return False
        b = track.held()
        return bool(b.charging or (math.isfinite(b.current) and b.current > 0.0))

    def _bumper_edge(self, now: float) -> tuple[bool, bool]:
        """(pressed, began): the bumper now (a stale reading is not a press) and whether a press
        began this step. The one place the edge is taken: it moves the remembered state on."""
        track = self._tracks["bumper"]
        pressed = bool(track.held().pressed) if track.fresh(now, self.config.sensor_timeout_s) else False
        began = pressed and not self._pressed
        self._pressed = pressed
        return pressed, began

    def _bumper_contact(self, now: float) -> bool:
        """A new press starts a back-off; True on the step the contact began (a collision)."""
        _, began = self._bumper_edge(now)
        if began:
            self.collisions += 1
            self._backoff_until = now + self.config.backoff_s
            self._remember_contact()
        return began

    def _remember_contact(self) -> None:
        """Keep where the body touched, for the shield (controller/safety/contact.py): the bumper is
        the one sensor that saw an edge in the blind wedge, and backing off does not clear it."""
        last, ranges = self._last, None if self._perception is None else self._perception.ranges
        self._near.bumped(last.linear if last else 0.0, last.angular if last else 0.0, self.perceiver.ir, ranges,
                          (self._shield.left_columns, self._shield.right_columns))

    def _dock_drive(self, now: float) -> Drive:
        """controller/mission/docking.py decides; the charging contacts (BatteryState) end DOCKING."""
        if self._docking is None:
            self._docking = docking.begin(None, now, self._docking_cfg)
        track = self._tracks["dock"]
        dock = track.latest
        fresh = track.fresh(now, self.config.sensor_timeout_s)
        detection = (docking.DockPose(dock.x, dock.y, dock.yaw)
                     if dock is not None and track.stamp > self._docking.seen_at and fresh else None)
        seen = None
        if self._perception is not None and self._fault is None:
            ir_centre = float(self.perceiver.ir[1])
            seen = docking.Surroundings(self._perception.ranges, self._perception.unknown, ir_centre,
                                        not math.isnan(ir_centre),
                                        self.perceiver.depth_return(*self._shield.ahead_columns),
                                        self._near.blocking())
        final = self._docking.phase in (docking.Phase.DRIVE_IN, docking.Phase.CONTACT)
        pressed, edge = self._bumper_edge(now)
        began = edge and not final     # touching the dock is no collision
        self.collisions += int(began)
        self._docking, c = docking.docking_step(self._docking, detection, seen, pressed, now, self._shield,
                                                self._docking_cfg)
        self.vetoes += int(c.vetoed)
        return Drive(c.linear, c.angular, None, c.reason, vetoed=c.vetoed, collision=began)

    def _epsilon(self) -> float:
        if self.config.epsilon is not None:
            return self.config.epsilon
        return self.epsilon_schedule.value(self.steps) if self.learning else DEPLOY_EPSILON

    def diagnostics(self, now: float) -> dict[str, Any]:
        """What the node publishes on `diagnostics`; built on demand, off the step's hot path."""
        return report.controller_diagnostics(self, now)

    def place_trail(self) -> np.ndarray | None:
        """The trail home in the odom frame, (N, 2), dock's end first; None while unreliable."""
        return self.place.trail()

    # -- state for checkpoints (controller/core/state.py) ----------------------------------------------

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return state.controller_state(self)

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any], exact: bool = True) -> None:
        """exact: everything, for a run whose inputs continue where they stopped (the
        deterministic resume test). Otherwise (a real restart: time and the world moved on)
        only the counters and the RNG; filters, stack, sensor tracks and the mission mode
        start afresh from the new readings. Checked whole before anything changes."""
        state.restore_controller_state(self, arrays, meta, exact)


def check_policy_matches(config: ControllerConfig, policy: QPolicy) -> None:
    """The action velocities the model was trained with must be the ones we drive."""
    trained = tuple(tuple(float(v) for v in pair) for pair in policy.metadata.action_velocities)
    ours = config.action_velocities()
    if len(trained) != len(ours) or any(abs(a - b) > 1e-6 for p, q in zip(trained, ours, strict=False)
                                        for a, b in zip(p, q, strict=False)):
        raise ControllerConfigError(
            f"model {policy.model_id}: action_velocities: expected {ours} (linear_speed, angular_speed), "
            f"found {trained} (model)"
        )


