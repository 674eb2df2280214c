"""params/controller.yaml: every node parameter with its default, in step with the parameter
table (controller/ros/parameters.py), and a node started on it has exactly those values.

The table check needs no DDS; one check runs a real node (marker `ros`).
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import yaml

from controller.ros.parameters import NODE_NAME, SPECS, default_model_path

PARAMS_FILE = Path(__file__).resolve().parent.parent / "params" / "controller.yaml"
# Not in the file, by design: the shipped model's path depends on where the package is installed.
LEFT_OUT = {"model_path"}


def file_values() -> dict:
    document = yaml.safe_load(PARAMS_FILE.read_text())
    assert list(document) == [NODE_NAME], f"{PARAMS_FILE}: expected the one node {NODE_NAME!r}"
    assert list(document[NODE_NAME]) == ["ros__parameters"]
    return document[NODE_NAME]["ros__parameters"]


def test_the_file_and_the_table_agree_both_ways():
    values = file_values()
    assert set(values) - set(SPECS) == set(), "in the file, not a node parameter"
    assert set(SPECS) - set(values) == LEFT_OUT, "a node parameter the file lacks"
    for name, value in values.items():
        spec = SPECS[name]
        assert type(value) is spec.kind, f"{name}: {value!r} is {type(value).__name__}, the table's is {spec.kind}"
        assert value == spec.default, f"{name}: the file has {value!r}, the table {spec.default!r}"


def test_each_parameter_has_a_comment_and_the_left_out_are_explained():
    lines = PARAMS_FILE.read_text().splitlines()
    for index, line in enumerate(lines):
        if line.startswith("    ") and not line.lstrip().startswith("#"):
            assert lines[index - 1].lstrip().startswith("#"), f"{line.strip()}: no comment above it"
    head = "\n".join(line for line in lines if line.startswith("#"))
    assert all(name in head for name in LEFT_OUT)


# -- through a running node (DDS) ---------------------------------------------------------------


def _value(msg) -> bool | int | float | str:
    from rcl_interfaces.msg import ParameterType

    return {ParameterType.PARAMETER_BOOL: msg.bool_value, ParameterType.PARAMETER_INTEGER: msg.integer_value,
            ParameterType.PARAMETER_DOUBLE: msg.double_value, ParameterType.PARAMETER_STRING: msg.string_value,
            }[msg.type]


def _read_back(side, process, names: list[str]) -> dict:
    from rcl_interfaces.srv import GetParameters

    up = side.spin_until(lambda: side.node.count_publishers("cmd_vel") > 0 or process.proc.poll() is not None, 30.0)
    assert up and process.proc.poll() is None, process.output()
    got = side.call(GetParameters, f"/{NODE_NAME}/get_parameters", GetParameters.Request(names=names)).values
    return {name: _value(msg) for name, msg in zip(names, got, strict=True)}


@pytest.mark.ros
def test_mmqn_run_on_the_params_file_has_exactly_its_values(tmp_path):
    from tests.ros_helpers import NodeProcess, node_process, ros_side, unique_domain_id

    # The shipped file holds the defaults, so a copy with one value changed shows the file is read.
    edited = tmp_path / "controller.yaml"
    edited.write_text(PARAMS_FILE.read_text().replace("dock_attempts: 3\n", "dock_attempts: 4\n"))
    domain, other_domain = unique_domain_id(), unique_domain_id()
    other = NodeProcess(["run", "--seed", "0", "--ros-args", "--params-file", str(edited)], other_domain)  # 2 cores
    try:
        expected = {**file_values(), "model_path": str(default_model_path())}
        names = sorted(expected)
        with node_process(["run", "--seed", "0", "--ros-args", "--params-file", str(PARAMS_FILE)], domain) as process, \
                ros_side(domain) as side:
            read = _read_back(side, process, names)
            assert read == expected
            assert {n: type(v) for n, v in read.items()} == {n: type(v) for n, v in expected.items()}, \
                "a parameter read back with another type"
            process.signal(signal.SIGINT)
            assert process.wait(timeout=20) == 0, process.output()
        with ros_side(other_domain) as side:
            read = _read_back(side, other, ["dock_attempts", "seek_epsilon"])
            assert read == {"dock_attempts": 4, "seek_epsilon": 0.3}
        other.signal(signal.SIGINT)
        assert other.wait(timeout=20) == 0, other.output()
    finally:
        other.close()
