"""Fixtures that several test modules share. Plain helpers (model builders, worlds, ROS
processes) stay importable modules: tests/controller_fixtures.py, tests/checkpoint_helpers.py,
tests/model_helpers.py, tests/ros_helpers.py, tests/worlds.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.checkpoint.store import CheckpointStore
from tests.checkpoint_helpers import new_store

# -- checkpoints (test_checkpoint_store, test_checkpoint_damage, test_checkpoint_crash) ---------


@pytest.fixture
def directory(tmp_path: Path) -> Path:
    """Where a test's checkpoint store keeps its checkpoints (not made yet: the store makes it)."""
    return tmp_path / "checkpoints"


@pytest.fixture
def store(directory: Path) -> CheckpointStore:
    return new_store(directory)

