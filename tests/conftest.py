"""Fixtures that several test modules share. Plain helpers (model builders, worlds, ROS
processes) stay importable modules: tests/controller_fixtures.py, tests/checkpoint_helpers.py,
tests/model_helpers.py, tests/ros_helpers.py, tests/worlds.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.checkpoint.store import CheckpointStore
from tests.checkpoint_helpers import new_store
from tests.controller_fixtures import write_model
from tests.model_helpers import make_model

# -- checkpoints (test_checkpoint_store, test_checkpoint_damage, test_checkpoint_crash) ---------


@pytest.fixture
def directory(tmp_path: Path) -> Path:
    """Where a test's checkpoint store keeps its checkpoints (not made yet: the store makes it)."""
    return tmp_path / "checkpoints"


@pytest.fixture
def store(directory: Path) -> CheckpointStore:
    return new_store(directory)


# -- models (test_core, test_near_field; test_model, test_model_refusals) --------------------------


@pytest.fixture(scope="module")
def forward_model(tmp_path_factory) -> Path:
    """A small random Q-network biased to drive forward: shows the shield and the modes at work."""
    return write_model(tmp_path_factory.mktemp("m") / "fwd.onnx", bias_forward=50.0)


@pytest.fixture(scope="module")
def tiny():
    """A model for 5 frames with the TINY hidden layers: (ModelProto, ModelMetadata, weights)."""
    return make_model()


# -- `pytest --jetson` (make test-jetson): the board's Python, numpy and onnxruntime ---------------
# The tests that need what the robot does not have (pybullet, gymnasium, torch, rclpy; hil_sim and
# training import them) are named here, so that the rest must import and run there: a test that
# is not listed and skips on a missing import fails the run instead of hiding the breakage.

HOST_ONLY_MODULES = {
    "test_cli": "hil_sim", "test_cli_bad_input": "hil_sim, torch", "test_contact_loop": "pybullet",
    "test_doc_commands": "hil_sim, training", "test_docking": "hil_sim", "test_env": "gymnasium",
    "test_faults": "hil_sim", "test_hil": "rclpy, pybullet", "test_hil_docking": "rclpy, pybullet",
    "test_hil_homing": "rclpy, pybullet",
    "test_hil_options": "hil_sim", "test_hil_units": "hil_sim", "test_homing": "pybullet",
    "test_learner": "torch", "test_maps": "hil_sim",
    "test_node": "rclpy", "test_place_node": "rclpy", "test_node_learning": "rclpy",
    "test_odom_drift": "hil_sim", "test_send_home": "hil_sim",
    "test_quiet_output": "pybullet, torch",
    "test_ros_conversions": "rclpy", "test_sensors": "pybullet",
    "test_baselines": "training", "test_sweep_eval": "training", "test_training": "torch", "test_world": "pybullet",
    "test_training_place": "torch, hil_sim", "test_training_loops": "torch, hil_sim",
    "test_sweep_ray": "ray, torch",
    "test_sweep_coverage": "torch, hil_sim", "test_target_cache": "torch",
}
HOST_ONLY_TESTS = {
    "test_policy.py::test_parity_with_torch_sequential": "torch",
    "test_reward.py::test_training_config_carries_the_columns_into_the_env": "training",
    "test_reward.py::test_the_env_pays_for_each_cell_first_visited_and_training_carries_the_value": "hil_sim",
    "test_reward.py::test_learning_on_the_robot_uses_the_reward_the_model_was_trained_with": "training",
}
HOST_ONLY_MARKERS = ("ros", "hil")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--jetson", action="store_true",
                     help="only the tests that need no pybullet, gymnasium, torch or rclpy (make test-jetson)")


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    if config.getoption("--jetson") and collection_path.stem in HOST_ONLY_MODULES:
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.getoption("--jetson"):
        return
    kept, host = [], []
    for item in items:
        name = item.nodeid.rsplit("/", 1)[-1].split("[", 1)[0]
        if name in HOST_ONLY_TESTS or any(item.get_closest_marker(m) for m in HOST_ONLY_MARKERS):
            host.append(item)
        else:
            kept.append(item)
    if host:
        config.hook.pytest_deselected(items=host)
    items[:] = kept
    config.stash[_jetson_counts] = (len(kept), len(host))


_jetson_counts = pytest.StashKey[tuple[int, int]]()


def _import_skip(report) -> bool:
    return report.skipped and "could not import" in str(report.longrepr)


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector):
    report = yield
    if collector.config.getoption("--jetson") and _import_skip(report):
        report.outcome = "failed"       # a module that needs a host-only package: list it above
    return report


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if item.config.getoption("--jetson") and _import_skip(report):
        report.outcome = "failed"       # a test that needs a host-only package: list it above
    return report


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:
    if config.getoption("--jetson") and _jetson_counts in config.stash:
        kept, host = config.stash[_jetson_counts]
        terminalreporter.write_line(
            f"jetson: {kept} tests selected; {len(HOST_ONLY_MODULES)} modules and {host} tests left to the host "
            f"(they need pybullet, gymnasium, torch or rclpy)")
