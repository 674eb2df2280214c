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
