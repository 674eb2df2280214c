"""The ROS 2 controller node (docs/design.md §3): a thin adapter over controller.core.controller.Controller.

Subscriptions only convert and store the latest reading; one timer on the node's clock
(ROS time under use_sim_time) steps the controller and publishes exactly one cmd_vel per
tick, so a lockstep simulator can wait for it. Only rclpy API shared by Humble and Jazzy.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Generator
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_policy_name_from_kind,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import BatteryState, Image, Range
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

try:   # A Kobuki base's sound interface, where its messages are installed (kobuki_ros_interfaces)
    from kobuki_ros_interfaces.msg import Sound as KobukiSound
except ImportError:  # not on this machine, nor on a base without it: the topic and diagnostic suffice
    KobukiSound = None

try:   # Jazzy's name; Humble only has rclpy.qos_event (deprecated, with a warning, in Jazzy)
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
except ImportError:  # pragma: no cover - Humble
    from rclpy.qos_event import PublisherEventCallbacks, SubscriptionEventCallbacks

from controller.checkpoint.store import CheckpointStore, check_store_directory
from controller.core.controller import Command, Controller, check_policy_matches
from controller.errors import UserInputError
from controller.learning.learning_core import OnlineConfig
from controller.learning.runtime import OnlineRuntime
from controller.mission.modes import Mode
from controller.policy.contract import check_model_file
from controller.policy.model_file import read_weights
from controller.policy.onnx_policy import PolicyConfig, QPolicy
from controller.ros import conversions as rc
from controller.ros.latest import LatestReadings
from controller.ros.parameters import (
    NODE_NAME,
    PARAMS,
    SPECS,
    apply_runtime_config,
    check_change,
    coerce,
    config_from_values,
    mission_mode,
    model_place_input,
    unknown_parameters_line,
)
from controller.ros.place_path import TrailPublisher, ZeroSpells, describe_place, place_warnings

IR_TOPICS = ("ir/left", "ir/center", "ir/right")
MODE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_PERIOD_S = 1.0      # at least this often; at once when the level or reason changes
WARN_MODES = (Mode.LOW_BATTERY,)
ERROR_MODES = (Mode.SAFE_STOP, Mode.HUMAN_ASSIST)   # a person must act
SAVE_ANSWER_TIMEOUT_S = 60.0    # ~/save_checkpoint gives up waiting for the writer after this
SHUTDOWN_SAVE_TIMEOUT_S = 60.0
PLACE_MEMORY_PERIOD_S = 1.0     # ~/place_memory at most this often, and only when the trail changed


class _Until:
    """Awaitable in an rclpy service coroutine: the executor resumes it at each wake-up (the
    control timer's, at least), so waiting for a checkpoint never holds the control loop."""

    def __init__(self, done: Callable[[], bool]) -> None:
        self._done = done

    def __await__(self) -> Generator[None, None, None]:
        while not self._done():
            yield


class ControllerNode(Node):
    def __init__(self, *, parameter_overrides: list[Parameter] | None = None, context: Any = None,
                 policy_config: PolicyConfig | None = None, seed: int | None = None) -> None:
        super().__init__(NODE_NAME, parameter_overrides=parameter_overrides, context=context)
        self._values = {spec.name: coerce(spec.name, self.declare_parameter(
            spec.name, spec.default, ParameterDescriptor(description=spec.description, dynamic_typing=True)).value)
            for spec in PARAMS}
        self._place_input = model_place_input(str(self._values["model_path"]))   # the model's, no parameter
        self.config = config_from_values(self._values, self._place_input)
        self._warn_unknown_parameters()
        self.policy = QPolicy.load(str(self._values["model_path"]), self.config.expected_contract(),
                                   policy_config or PolicyConfig(), logging.getLogger("mmqn.policy"))
        check_policy_matches(self.config, self.policy)
        self._rng = np.random.default_rng(seed)
        self.runtime = self._online_runtime()
        # Learning on at start-up: continue from the newest intact checkpoint (applied at the first tick).
        self._resume = self.runtime.load_latest() if self.config.learning else None
        self.controller: Controller | None = None   # made at the first tick: under sim time, /clock's time
        self._problems: dict[str, str] = {}          # bad messages and QoS mismatches, for diagnostics
        self._inputs = LatestReadings(self.get_logger(), self._problems)
        self._mode: Mode | None = None
        self._loop = (0.0, 0.0)                     # last and max step + publish time since the last report
        self._reported: tuple[str, str] | None = None
        self._reported_at = -math.inf

        sensor = qos_profile_sensor_data     # best effort, keep last 5: matches any publisher
        inputs = self._inputs                # subscriptions only convert and store (controller/ros/latest.py)
        self._subscribe(Image, "depth/image_raw", inputs.depth, sensor)
        for index, topic in enumerate(IR_TOPICS):
            self._subscribe(Range, topic, lambda msg, i=index: inputs.ir(i, msg), sensor)
        self._subscribe(BatteryState, "battery_state", inputs.battery, sensor)
        self._subscribe(PoseStamped, "detected_dock_pose", inputs.dock, sensor)
        self._subscribe(Bool, "bumper", lambda msg: inputs.bumper(msg, self._now()), sensor)
        self._subscribe(Odometry, "odom", self._on_odom, sensor)   # optional: none is not a fault
        self._cmd = self._publisher(Twist, "cmd_vel", QoSProfile(depth=10))
        self._diag = self._publisher(DiagnosticArray, "diagnostics", QoSProfile(depth=10))
        self._mode_pub = self._publisher(String, "~/mode", MODE_QOS)
        # The mode's name stays alone on ~/mode (docs/design.md §3); each transition, with its reason and
        # the battery level, goes out as JSON here, and the request for a person on ~/human_assist.
        self._transition_pub = self._publisher(String, "~/mode_transition", MODE_QOS)
        self._assist_pub = self._publisher(String, "~/human_assist", MODE_QOS)
        self._trail = TrailPublisher(self._publisher(Path, "~/place_memory", MODE_QOS).publish)
        self._sound_pub = None if KobukiSound is None else self._publisher(KobukiSound, "commands/sound",
                                                                           QoSProfile(depth=10))
        self.create_service(Trigger, "~/pause_learning", lambda _req, res: self._set_learning(False, res))
        self.create_service(Trigger, "~/resume_learning", lambda _req, res: self._set_learning(True, res))
        # A coroutine in a callback group of its own: while it waits for the writer, the default
        # group (the control timer, subscriptions) keeps running, which it could not in the same group.
        self.create_service(Trigger, "~/save_checkpoint", self._save_checkpoint,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._timer = self.create_timer(self.config.control_period_s, self._tick)   # on the node's clock
        self._place_timer = self.create_timer(PLACE_MEMORY_PERIOD_S, self._publish_place)   # off the tick
        self._zero_spells = ZeroSpells()
        self.get_logger().info(f"model {self.policy.model_id} on {self.policy.provider}, "
                               f"{self.config.control_rate_hz:g} Hz, memory {self.config.memory_frames}, "
                               f"place input {describe_place(self._place_input)}")

    def _online_runtime(self) -> OnlineRuntime:
        path, contract = str(self._values["model_path"]), self.config.expected_contract()
        weights = read_weights(check_model_file(path, contract)[0], path)
        directory = str(self._values["checkpoint_dir"])
        store = None if not directory else CheckpointStore(check_store_directory(directory), self.policy.model_id,
                                                           self.config.memory_frames,
                                                           logger=logging.getLogger("mmqn.checkpoint"))
        return OnlineRuntime(OnlineConfig(), self.config, self.policy, weights, store=store,
                             checkpoint_period_s=float(self._values["checkpoint_period_s"]),
                             logger=logging.getLogger("mmqn.online"))

    def _warn_unknown_parameters(self) -> None:
        """A -p or --params-file value for this node that no parameter takes: one warning at start
        naming it and the nearest real name (rclpy keeps undeclared overrides and ignores them)."""
        given = getattr(self, "_parameter_overrides", {})   # rclpy's: every override for this node
        line = unknown_parameters_line([name for name in given if not self.has_parameter(name)])
        if line is not None:
            self.get_logger().warning(line)

    # -- wiring, with incompatible-QoS reports --------------------------------------------

    def _qos_problem(self, topic: str, side: str) -> Callable[[Any], None]:
        def report(event: Any) -> None:
            policy = qos_policy_name_from_kind(event.last_policy_kind)
            text = f"{side} QoS incompatible with {event.total_count} endpoint(s), policy {policy}"
            self._problems[f"qos.{topic}"] = text
            self.get_logger().warning(f"{topic}: {text}")
        return report

    def _subscribe(self, msg_type: Any, topic: str, callback: Any, qos_profile: QoSProfile) -> None:
        events = SubscriptionEventCallbacks(incompatible_qos=self._qos_problem(topic, "requested"))
        self.create_subscription(msg_type, topic, callback, qos_profile, event_callbacks=events)

    def _publisher(self, msg_type: Any, topic: str, qos_profile: QoSProfile) -> Any:
        events = PublisherEventCallbacks(incompatible_qos=self._qos_problem(topic, "offered"))
        return self.create_publisher(msg_type, topic, qos_profile, event_callbacks=events)

    # -- subscriptions: convert and store ---------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        if self._inputs.odom(msg):   # the trail home goes out in the odometry's frame, as received
            self._trail.frame_id = msg.header.frame_id

    # -- the control loop ---------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _tick(self) -> None:
        started = time.perf_counter()
        now = self._now()
        if self.controller is None:
            self.controller = Controller(self.config, self.policy, self._rng, now)
            self.runtime.attach(self.controller)
            if self._resume is not None:   # a real restart: learning state exact, a new episode
                self.runtime.restore(self._resume, exact=False)
                self._resume = None
        try:
            command = self.runtime.step(self._inputs.readings(), now)
        except Exception as error:  # noqa: BLE001 - whatever failed, the robot stops and says why
            command = Command(0.0, 0.0, Mode.SAFE_STOP, None, f"controller step failed: {error}")
            self.get_logger().error(command.reason, throttle_duration_sec=5.0)
        self._cmd.publish(rc.velocity_to_twist(command.linear, command.angular))
        if command.mode is not self._mode:
            self._mode = command.mode
            self._mode_pub.publish(String(data=command.mode.value))
            if command.transition is not None:
                self._announce(command)
        zeros = self._zero_spells.news(None if self.controller is None else self.controller.place_feed)
        if zeros is not None:
            self.get_logger().warning(zeros)
        elapsed = time.perf_counter() - started
        self._loop = (elapsed, max(elapsed, self._loop[1]))
        self._report(command, now)

    def _announce(self, command: Command) -> None:
        t = command.transition
        assert t is not None
        battery = "unknown" if t.battery is None or not math.isfinite(t.battery) else f"{t.battery:.3f}"
        self.get_logger().info(f"mode {t.source.value} -> {t.target.value}: {t.reason} (battery {battery})")
        self._transition_pub.publish(String(data=json.dumps(
            {"time": t.time, "source": t.source.value, "target": t.target.value, "reason": t.reason,
             "battery": t.battery if battery != "unknown" else None})))
        if t.target is Mode.HUMAN_ASSIST:
            request = (f"HUMAN_ASSIST: {t.reason}; battery {battery}; put the robot on its dock "
                       "(it resumes by itself once BatteryState reports charging)")
            self._assist_pub.publish(String(data=request))
            self.get_logger().error(request)
            if self._sound_pub is not None:
                self._sound_pub.publish(KobukiSound(value=KobukiSound.ERROR))
        elif t.source is Mode.HUMAN_ASSIST:
            self._assist_pub.publish(String(data=f"resolved: {t.target.value} ({t.reason})"))

    def _report(self, command: Command, now: float) -> None:
        """A fault (a stale or missing sensor, non-finite Q-values, a failed step) puts the core
        in SAFE_STOP with the fault as the command's reason: ERROR. The full report is built
        only when it is published: at once on a change, else once a DIAGNOSTICS_PERIOD_S of the
        node's clock (sim time under use_sim_time; a clock that jumps back reports at once)."""
        if command.mode in ERROR_MODES:
            level = "ERROR"
        elif self._problems or command.mode in WARN_MODES:
            level = "WARN"
        else:
            level = "OK"
        if (level, command.reason) == self._reported and 0.0 <= now - self._reported_at < DIAGNOSTICS_PERIOD_S:
            return
        self._reported, self._reported_at = (level, command.reason), now
        values = self.runtime.diagnostics(now)
        learner = values["learner"]
        if level == "OK" and (values["refused"] or learner["checkpoint_error"] or learner["failed"]):
            level = "WARN"
        level, message = place_warnings(values, level, command.reason)
        values.update(loop_ms=round(self._loop[0] * 1e3, 3), loop_max_ms=round(self._loop[1] * 1e3, 3),
                      problems=dict(self._problems), model_path=self._values["model_path"])
        self._loop = (self._loop[0], 0.0)
        self._diag.publish(rc.diagnostics_to_msg(values, level, message, now, NODE_NAME))

    def _publish_place(self) -> None:
        """~/place_memory, on a timer of its own: the trail home, when it changed."""
        place_trail = getattr(self.controller, "place_trail", None)   # the core's, from issue 15 on
        if place_trail is None:
            return
        try:
            self._trail.offer(place_trail(), self._now())
        except Exception as error:  # noqa: BLE001 - the trail is for people to see: the mission goes on
            self._problems["place_memory"] = f"~/place_memory: {error}"
            self.get_logger().warning(f"~/place_memory: not published: {error}", throttle_duration_sec=5.0)
        else:
            self._problems.pop("place_memory", None)

    def stop(self) -> None:
        """The last word on cmd_vel is a zero twist; wait (briefly) until subscribers have it."""
        self._timer.cancel()
        self._place_timer.cancel()
        self._cmd.publish(rc.zero_twist())
        self._cmd.wait_for_all_acked(Duration(seconds=1.0))
        if self.runtime.store is not None and self.controller is not None:
            path = self.runtime.close(save=True, timeout=SHUTDOWN_SAVE_TIMEOUT_S)
            if path is not None:
                self.get_logger().info(f"shutdown checkpoint saved: {path}")
            else:
                self.get_logger().error(f"shutdown checkpoint not saved: {self.runtime.status['checkpoint_error']}")
        self.runtime.close(save=False)

    def destroy_node(self) -> None:
        self.runtime.close(save=False)   # the worker thread ends with the node
        super().destroy_node()

    # -- parameters and services ------------------------------------------------------------------

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        try:
            for param in params:
                if param.name in SPECS:
                    candidate = check_change(param.name, param.value, candidate, started=True)
            config = config_from_values(candidate, self._place_input)
        except UserInputError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._values, self.config = candidate, config
        self.runtime.checkpoint_period_s = float(candidate["checkpoint_period_s"])
        if self.controller is not None:
            apply_runtime_config(self.controller, config)
        return SetParametersResult(successful=True)

    def _set_learning(self, on: bool, response: Trigger.Response) -> Trigger.Response:
        """A pause while the core learns asks for a checkpoint at once (taken at the next step), so
        a resume before that step cannot cancel it; a pause while it does not learn saves nothing."""
        mode = mission_mode(self.controller)
        if on and mode is not Mode.EXPLORING:
            response.success = False
            response.message = f"mode {mode.value} holds learning paused; it resumes on return to EXPLORING"
            return response
        learned = self.controller is not None and self.controller.learning
        result = self.set_parameters([Parameter("learning", value=on)])[0]
        saving = ""
        if not on and result.successful and learned and self.runtime.store is not None:
            self.runtime.request_checkpoint("~/pause_learning")
            saving = "; a checkpoint is saved at the next step"
        response.success = result.successful
        response.message = result.reason or f"learning {'on' if on else 'off'}{saving}"
        return response

    async def _save_checkpoint(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """The controller's state is taken at the next tick and written by the runtime's worker;
        the answer waits for the write without holding the executor (the control timer runs on)."""
        if self.runtime.store is None:
            response.success = False
            response.message = ("no checkpoint store is configured: set checkpoint_dir "
                                f"(checkpoint_dir = {self._values['checkpoint_dir']!r})")
            return response
        future = self.runtime.request_checkpoint("~/save_checkpoint")
        deadline = time.monotonic() + SAVE_ANSWER_TIMEOUT_S
        await _Until(lambda: future.done() or time.monotonic() > deadline)
        if not future.done():
            response.success = False
            response.message = f"no answer from the checkpoint writer in {SAVE_ANSWER_TIMEOUT_S} s"
        elif future.exception() is not None:
            response.success, response.message = False, str(future.exception())
        else:
            response.success, response.message = True, str(future.result())
        return response
