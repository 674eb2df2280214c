"""The controller node with odometry in and the place memory out (docs/ros.md, Odometry): the node
in the test's own process, in a ROS domain of its own."""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from controller.core.config import ControllerConfig
from controller.policy.contract import ModelError, read_model_file
from controller.policy.place_input import PlaceInput
from controller.ros import conversions as rc
from controller.ros.node import MODE_QOS, ControllerNode
from controller.ros.place_path import TrailPublisher
from tests.controller_fixtures import write_model
from tests.model_helpers import with_props, write
from tests.ros_helpers import ros_side, unique_domain_id
from tests.test_node import Sensors

pytestmark = pytest.mark.ros

NODE = "/mmqn_controller"


# -- odometry in and the place memory out, with the node in this process --------------------------


@contextmanager
def node_in_process(overrides: list[Parameter] | None = None):
    """The node in the test side's Context (its executor spins both), so its readings can be seen."""
    with ros_side(unique_domain_id()) as side:
        node = ControllerNode(context=side.context, seed=0, parameter_overrides=overrides)
        side.executor.add_node(node)
        try:
            yield side, node
        finally:
            side.executor.remove_node(node)
            node.destroy_node()


def test_odometry_reaches_the_core_and_the_trail_goes_out():
    with node_in_process() as (side, node):
        seen: list = []
        step = node.runtime.step

        def recording(readings, now):
            seen.append(readings.odom)
            return step(readings, now)
        node.runtime.step = recording
        odom = side.node.create_publisher(Odometry, "odom", 5)
        assert side.spin_until(lambda: bool(seen), 30.0), "the node never ticked"
        assert seen[-1] is None, "odometry before any was published: the test shows nothing"
        stamp = side.now()

        def publish() -> None:
            odom.publish(rc.odometry(1.5, -0.5, 0.25, 0.2, -0.1, stamp, "robot1/odom", "robot1/base_footprint"))
        assert side.spin_until(lambda: seen[-1] is not None, 10.0, every=publish)
        reading = seen[-1]
        assert (reading.x, reading.y, reading.yaw, reading.linear, reading.angular) == \
            pytest.approx((1.5, -0.5, 0.25, 0.2, -0.1), abs=1e-9)
        assert reading.stamp == pytest.approx(stamp, abs=1e-9)

        # ~/place_memory: the core's trail (a stand-in for it until the core has one), in the frame received.
        trail = np.array([[0.0, 0.0], [1.0, 0.5], [1.5, -0.5]])
        node.controller.place_trail = lambda: trail
        paths: list = []
        side.node.create_subscription(Path, f"{NODE}/place_memory", paths.append, MODE_QOS)
        assert side.spin_until(lambda: bool(paths), 10.0), "no ~/place_memory"
        assert paths[0].header.frame_id == "robot1/odom"
        assert np.array_equal(rc.path_to_points(paths[0]), trail)


def test_the_trail_is_sent_only_when_it_changed():
    sent: list = []
    trail = TrailPublisher(sent.append)
    assert not trail.offer(None, 1.0)                      # no trail, nothing sent before: nothing to say
    assert trail.offer(np.array([[0.0, 0.0], [1.0, 0.0]]), 2.0)
    assert not trail.offer(np.array([[0.0, 0.0], [1.0, 0.0]]), 3.0)
    assert trail.offer(np.array([[0.0, 0.0], [1.0, 0.25]]), 4.0)
    trail.frame_id = "robot1/odom"                         # a driver restarted under a prefix: sent again
    assert trail.offer(np.array([[0.0, 0.0], [1.0, 0.25]]), 5.0)
    assert trail.offer(None, 6.0) and not trail.offer(None, 7.0)   # gone: one empty Path, then quiet
    assert [(len(m.poses), m.header.frame_id, rc.stamp_of(m)) for m in sent] == \
        [(2, "odom", 2.0), (2, "odom", 4.0), (2, "robot1/odom", 5.0), (0, "robot1/odom", 6.0)]
    with pytest.raises(ValueError, match="expected finite"):
        trail.offer(np.array([[math.nan, 0.0]]), 8.0)
    assert len(sent) == 4


def test_an_odometry_warning_is_at_least_warn_and_says_so():
    """The core's contract (issue 15): diagnostics()["odometry"]["warn"] non-empty -> WARN, or ERROR
    if it was ERROR, and the message names it; "place" goes out flattened. Stood in for here."""
    with node_in_process() as (side, node):
        diagnostics = node.runtime.diagnostics

        def with_odometry(now):
            return {**diagnostics(now), "odometry": {"state": "frozen", "warn": "frozen for 2.0 s while driving"},
                    "place": {"reliable": False, "why": "odometry frozen", "trail_m": 12.5}}
        node.runtime.diagnostics = with_odometry
        diags: list = []
        side.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: diags.extend(m.status),
                                      QoSProfile(depth=100))
        sensors = Sensors(side)

        def warned(level):
            def check(s):
                return rc.level_name(s) == level and s.message.endswith("; odometry: frozen for 2.0 s while driving")
            return check
        assert side.spin_until(lambda: any(map(warned("ERROR"), diags)), 30.0), \
            [(rc.level_name(s), s.message) for s in diags[-3:]]        # no sensors yet: SAFE_STOP stays ERROR
        start = len(diags)
        assert side.spin_until(lambda: any(map(warned("WARN"), diags[start:])), 10.0, every=sensors.publish), \
            [(rc.level_name(s), s.message) for s in diags[-3:]]        # driving (OK) becomes WARN
        values = rc.diagnostic_values(next(s for s in diags[start:] if warned("WARN")(s)))
        assert values["odometry.state"] == "frozen" and values["place.why"] == "odometry frozen"
        assert values["place.trail_m"] == "12.5"


# -- the place input: the model's, fed from odometry ----------------------------------------------

PLACE = PlaceInput(cells=5)


@pytest.fixture(scope="module")
def place_model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("place") / "place.onnx", ControllerConfig(place_input=PLACE))


def test_the_node_feeds_the_place_input_its_model_declares_and_warns_without_odometry(place_model):
    with node_in_process([Parameter("model_path", value=str(place_model))]) as (side, node):
        assert node.config.place_input == PLACE
        assert node.set_parameters([Parameter("battery_low", value=0.25)])[0].successful
        assert node.config.place_input == PLACE, "a run-time parameter change dropped the model's place input"
        diags: list = []
        side.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: diags.extend(m.status),
                                      QoSProfile(depth=100))
        sensors = Sensors(side)

        def zeros(s):
            return rc.level_name(s) == "WARN" and "; place input: no odometry (waiting): zeros" in s.message
        assert side.spin_until(lambda: any(map(zeros, diags)), 30.0, every=sensors.publish), \
            [(rc.level_name(s), s.message) for s in diags[-3:]]
        assert node.controller is not None and node.controller.place_feed.spells == 1
        assert node._zero_spells.seen == 1, "the spell of zeros was not warned of"


def test_a_model_whose_place_input_it_cannot_feed_is_refused_at_start(tmp_path, place_model):
    unknown = '{"cell_m": 0.5, "cells": 5, "drift_m": 50.0, "half_life_s": 120.0, "kind": "rooms-v1"}'
    path = write(with_props(read_model_file(place_model), place_input=unknown), tmp_path / "rooms.onnx")
    with ros_side(unique_domain_id()) as side, pytest.raises(ModelError) as refused:
        ControllerNode(context=side.context, parameter_overrides=[Parameter("model_path", value=str(path))])
    message = str(refused.value)
    assert "\n" not in message and str(path) in message and "mmqn.place_input" in message, message
    assert "'rooms-v1'" in message and "visits-v1" in message, message
