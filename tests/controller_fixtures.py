"""Small, real ONNX Q-networks for controller tests (bench/random_model.py builds them, no torch)."""

from __future__ import annotations

import json
from pathlib import Path

from bench.random_model import write_random_model
from controller.core.config import ControllerConfig
from controller.policy.onnx_policy import QPolicy


def write_model(path: Path, config: ControllerConfig | None = None, hidden=(32, 16), seed: int = 0,
                bias_forward: float = 0.0, training_config: str = json.dumps({"test": True})) -> Path:
    """A small random model (bench/random_model.py builds it) that `config`'s controller accepts."""
    write_random_model(path, config or ControllerConfig(), hidden, seed, bias_forward=bias_forward,
                       training_config=training_config)
    return path


def load_policy(path: Path, config: ControllerConfig | None = None) -> QPolicy:
    return QPolicy.load(path, (config or ControllerConfig()).expected_contract())
