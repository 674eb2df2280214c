"""The docking and battery parameters of the controller node (docs/docking.md; docs/ros.md).

Unit tests of the parameter table need no DDS; one check runs a real node (marker `ros`).
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.errors import UserInputError
from controller.ros.parameters import (
    DOCKING_PARAMS,
    SPECS,
    apply_runtime_config,
    check_change,
    coerce,
    config_from_values,
)
from tests.controller_fixtures import load_policy, write_model

# ControllerConfig's docking and battery fields (docs/docking.md) that must be parameters.
DOCKING_FIELDS = ("battery_critical", "seek_timeout_s", "seek_epsilon", "seek_scan_period_s", "docking_timeout_s",
                  "dock_attempts", "dock_contact_timeout_s", "dock_staging_distance", "dock_speed", "dock_turn_gain",
                  "undock_distance", "backoff_speed", "robot_radius", "dock_pursuit_lateral_factor",
                  "dock_pursuit_heading_deg", "dock_staged_short_factor", "dock_passed_factor",
                  "dock_passed_bearing_deg", "dock_approach_turn_deg", "dock_pursuit_min_distance")


def defaults() -> dict:
    return {spec.name: spec.default for spec in SPECS.values()}


def test_every_docking_field_is_a_parameter_with_the_configs_default_and_type():
    config = ControllerConfig()
    assert {spec.name for spec in DOCKING_PARAMS} == set(DOCKING_FIELDS)
    for name in DOCKING_FIELDS:
        spec = SPECS[name]
        assert spec.default == getattr(config, name) and spec.kind is type(getattr(config, name)), name
        assert spec.bounds is not None and spec.bounds.holds(spec.default), name
        assert spec.bounds.text(spec.kind) in spec.description, name   # `ros2 param describe` states the range
    assert config_from_values(defaults()) == config


def test_only_the_robots_geometry_is_fixed():
    assert [spec.name for spec in DOCKING_PARAMS if spec.fixed] == ["robot_radius"]


@pytest.mark.parametrize("name, value, message", [
    ("dock_attempts", 0, "dock_attempts = 0: expected an integer in [1, 20], found 0"),
    ("dock_attempts", 21, "dock_attempts = 21: expected an integer in [1, 20], found 21"),
    ("dock_attempts", 2.0, "dock_attempts = 2.0: expected an integer, found float"),
    ("seek_epsilon", 1.5, "seek_epsilon = 1.5: expected a number in [0, 1], found 1.5"),
    ("battery_critical", -0.1, "battery_critical = -0.1: expected a number in [0, 1], found -0.1"),
    ("seek_timeout_s", 0.0, "seek_timeout_s = 0.0: expected a number > 0, found 0.0"),
    ("docking_timeout_s", math.inf, "docking_timeout_s = inf: expected a number (double), found NaN or Inf"),
    ("dock_speed", 0.0, "dock_speed = 0.0: expected a number in (0, 1], found 0.0"),
    ("dock_staging_distance", 0.05, "dock_staging_distance = 0.05: expected a number in [0.1, 2], found 0.05"),
    ("undock_distance", "far", "undock_distance = 'far': expected a number (double), found str"),
    ("backoff_speed", True, "backoff_speed = True: expected a number (double), found bool"),
])
def test_bad_values_name_the_parameter_the_expected_and_the_found(name, value, message):
    with pytest.raises(UserInputError) as err:
        coerce(name, value)
    assert str(err.value) == message


def test_ints_are_fine_doubles_and_bounds_are_inclusive():
    assert coerce("seek_timeout_s", 30) == 30.0 and isinstance(coerce("seek_timeout_s", 30), float)
    assert coerce("seek_epsilon", 0) == 0.0 and coerce("seek_epsilon", 1.0) == 1.0
    assert coerce("dock_attempts", 1) == 1 and coerce("dock_attempts", 20) == 20
    assert coerce("battery_critical", 0.0) == 0.0       # 0 = never call a human on the battery


def test_battery_critical_must_stay_below_battery_low():
    with pytest.raises(UserInputError, match=r"battery_critical = 0\.25: expected .*< battery_low \(0\.2\)"):
        check_change("battery_critical", 0.25, defaults(), started=True)
    with pytest.raises(UserInputError, match=r"battery_critical = 0\.1: expected .*< battery_low \(0\.05\)"):
        check_change("battery_low", 0.05, defaults(), started=True)
    assert check_change("battery_critical", 0.15, defaults(), started=True)["battery_critical"] == 0.15


def test_robot_radius_is_refused_once_started_the_rest_are_not():
    with pytest.raises(UserInputError, match="robot_radius = 0.2: expected 0.175, the value the node started with"):
        check_change("robot_radius", 0.2, defaults(), started=True)
    assert check_change("robot_radius", 0.2, defaults(), started=False)["robot_radius"] == 0.2
    values = defaults()
    for name, value in (("dock_attempts", 5), ("seek_timeout_s", 30.0), ("seek_epsilon", 0.5),
                        ("docking_timeout_s", 60.0), ("battery_critical", 0.05)):
        values = check_change(name, value, values, started=True)
    config = config_from_values(values)
    assert (config.dock_attempts, config.seek_timeout_s, config.seek_epsilon) == (5, 30.0, 0.5)


def test_runtime_changes_reach_the_modes_and_the_docking(tmp_path):
    controller = Controller(ControllerConfig(), load_policy(write_model(tmp_path / "m.onnx")),
                            np.random.default_rng(0), now=0.0)
    values = defaults()
    for name, value in (("dock_attempts", 5), ("seek_timeout_s", 30.0), ("docking_timeout_s", 60.0),
                        ("battery_critical", 0.05), ("dock_speed", 0.05), ("undock_distance", 0.4)):
        values = check_change(name, value, values, started=True)
    apply_runtime_config(controller, config_from_values(values))
    modes, dock = controller._modes, controller._docking_cfg
    assert (modes.seek_timeout_s, modes.docking_timeout_s, modes.battery_critical) == (30.0, 60.0, 0.05)
    assert (dock.attempts, dock.dock_speed, dock.undock_distance) == (5, 0.05, 0.4)


def test_mmqn_run_has_a_flag_for_each():
    from mmqn_cli import run

    parser = argparse.ArgumentParser()
    run.add_arguments(parser)
    args = parser.parse_args(["--dock-attempts", "4", "--seek-epsilon", "0.2", "--battery-critical", "0.05"])
    assert (args.dock_attempts, args.seek_epsilon, args.battery_critical) == (4, 0.2, 0.05)
    assert args.seek_timeout_s is None      # not given: the node's default (or -p) holds


# -- through a running node (DDS) ---------------------------------------------------------------


@pytest.mark.ros
def test_a_running_node_declares_them_and_refuses_bad_sets():
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter

    from tests.ros_helpers import NodeProcess, node_process, ros_side, unique_domain_id

    domain = unique_domain_id()
    bad_start = NodeProcess(["run", "--ros-args", "-p", "dock_attempts:=0"], domain)   # in parallel: 2 cores
    try:
        args = ["run", "--seed", "0", "--dock-attempts", "5", "--ros-args", "-p", "seek_epsilon:=0.5"]
        with node_process(args, domain) as process, ros_side(domain) as side:
            node = "/mmqn_controller"
            up = side.spin_until(lambda: side.node.count_publishers("cmd_vel") > 0 or process.proc.poll() is not None,
                                 30.0)
            assert up and process.proc.poll() is None, process.output()
            names = ["dock_attempts", "seek_epsilon", "seek_timeout_s"]
            got = side.call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=names)).values
            assert (got[0].integer_value, got[1].double_value, got[2].double_value) == (5, 0.5, 600.0)

            def set_(name, value):
                request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
                result = side.call(SetParameters, f"{node}/set_parameters", request).results[0]
                return result.successful, result.reason

            assert set_("dock_attempts", 0) == (False, "dock_attempts = 0: expected an integer in [1, 20], found 0")
            ok, reason = set_("battery_critical", 0.3)
            assert not ok and "battery_critical = 0.3" in reason and "< battery_low (0.2)" in reason
            assert set_("seek_timeout_s", 30) == (True, "")
            assert process.proc.poll() is None
        assert bad_start.wait(timeout=60) == 2
        out = bad_start.output()
        assert "dock_attempts = 0: expected an integer in [1, 20], found 0" in out and "Traceback" not in out, out
    finally:
        bad_start.close()
