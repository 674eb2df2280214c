"""Small, real ONNX Q-networks for controller tests, built with onnx.helper (no torch)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controller.core.config import ControllerConfig
from controller.policy.contract import build_metadata, build_q_network, save_model
from controller.policy.onnx_policy import QPolicy


def random_weights(width: int, hidden: tuple[int, ...] = (32, 16), seed: int = 0, bias_forward: float = 0.0):
    rng = np.random.default_rng(seed)
    sizes = (width, *hidden, 3)
    layers = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=False):
        w = rng.normal(0.0, 1.0 / np.sqrt(fan_in), size=(fan_out, fan_in)).astype(np.float32)
        layers.append((w, np.zeros(fan_out, dtype=np.float32)))
    if bias_forward:
        layers[-1][1][2] = bias_forward  # a policy that prefers forward: shows the shield at work
    return layers


def write_model(path: Path, config: ControllerConfig = ControllerConfig(), hidden=(32, 16), seed: int = 0,
                bias_forward: float = 0.0, training_config: str = json.dumps({"test": True})) -> Path:
    contract = config.expected_contract()
    weights = random_weights(contract.width, hidden, seed, bias_forward)
    metadata = build_metadata(weights, contract, training_config=training_config,
                              action_velocities=config.action_velocities(),
                              rng=np.random.default_rng(seed))
    save_model(build_q_network(weights, metadata), path)
    return path


def load_policy(path: Path, config: ControllerConfig = ControllerConfig()) -> QPolicy:
    return QPolicy.load(path, config.expected_contract())
