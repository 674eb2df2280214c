"""Random-weight Q-networks as real ONNX models: what the benchmarks time and the tests load.

The one builder of such models (benchmarks, tests and the learning measurements all call it),
so a model built for a test passes the same contract checks as a trained, exported one. Robot
code never builds random networks: it loads the shipped model.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import onnx

from controller.core.config import ControllerConfig
from controller.policy.contract import ExpectedContract, ModelMetadata
from controller.policy.model_file import build_metadata, build_q_network, save_model

PAPER_LAYERS = (512, 256)   # the paper's 80·n -> 512 -> 256 -> 3


def random_weights(width: int, hidden: tuple[int, ...] = PAPER_LAYERS, seed: int = 0, *,
                   bias_scale: float = 0.0, bias_forward: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W [out, in], b [out]) per layer, W ~ N(0, 1/fan_in). Biases are zero, or ~ N(0, bias_scale)
    drawn after each layer's W when bias_scale > 0; bias_forward > 0 adds to the forward action's
    output bias (a policy that prefers forward: shows the shield at work)."""
    rng = np.random.default_rng(seed)
    layers = []
    for fan_in, fan_out in itertools.pairwise((width, *hidden, 3)):
        w = rng.normal(0.0, 1.0 / np.sqrt(fan_in), size=(fan_out, fan_in)).astype(np.float32)
        b = (rng.normal(0.0, bias_scale, size=fan_out).astype(np.float32) if bias_scale > 0
             else np.zeros(fan_out, dtype=np.float32))
        layers.append((w, b))
    if bias_forward:
        layers[-1][1][2] += bias_forward
    return layers


def random_model(contract: ExpectedContract, action_velocities: tuple[tuple[float, float], ...],
                 hidden: tuple[int, ...] = PAPER_LAYERS, seed: int = 0, *, bias_scale: float = 0.0,
                 bias_forward: float = 0.0, training_config: str = json.dumps({"random": True}),
                 ) -> tuple[onnx.ModelProto, ModelMetadata, list[tuple[np.ndarray, np.ndarray]]]:
    """A checked model of random weights for `contract`, its metadata (probe drawn with `seed`), and the weights."""
    weights = random_weights(contract.width, hidden, seed, bias_scale=bias_scale, bias_forward=bias_forward)
    metadata = build_metadata(weights, contract, training_config=training_config,
                              action_velocities=action_velocities, rng=np.random.default_rng(seed))
    return build_q_network(weights, metadata), metadata, weights


def write_random_model(path: Path, config: ControllerConfig, hidden: tuple[int, ...] = PAPER_LAYERS, seed: int = 0,
                       *, bias_forward: float = 0.0, training_config: str = json.dumps({"random": True}),
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Write a random model that `config`'s controller accepts to `path`; returns its weights."""
    model, _, weights = random_model(config.expected_contract(), config.action_velocities(), hidden, seed,
                                     bias_forward=bias_forward, training_config=training_config)
    save_model(model, path)
    return weights
