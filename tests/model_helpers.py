"""Q-network builders and probes for the model-contract tests (test_model, test_model_refusals,
test_policy): onnx.helper graphs from seeded weights, no torch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import helper

from bench.random_model import random_model, random_weights
from controller.policy.contract import ExpectedContract, ModelError, check_model_file
from controller.policy.model_file import save_model

TRAINING_CONFIG = json.dumps({"gamma": 0.99, "lr": 1e-4, "memory_frames": 5}, sort_keys=True)
VELOCITIES = ((0.0, 0.8), (0.0, -0.8), (0.3, 0.0))
TINY = (16, 8)          # 80·n -> 16 -> 8 -> 3: fast enough for every refusal
PAPER = (512, 256)      # 400 -> 512 -> 256 -> 3
PAPER_CONTRACT = ExpectedContract()   # 5 frames, 5 Hz


def seeded_weights(width: int, hidden: tuple[int, ...] = TINY, seed: int = 0):
    return random_weights(width, hidden, seed, bias_scale=0.05)   # non-zero biases: the export must carry them


def numpy_forward(weights, x: np.ndarray) -> np.ndarray:
    h = np.asarray(x, dtype=np.float32)
    for i, (w, b) in enumerate(weights):
        h = h @ w.T + b
        if i < len(weights) - 1:
            h = np.maximum(h, 0.0)
    return h


def make_model(contract: ExpectedContract = PAPER_CONTRACT, hidden=TINY, seed: int = 0):
    return random_model(contract, VELOCITIES, hidden, seed, bias_scale=0.05, training_config=TRAINING_CONFIG)


def write(model: onnx.ModelProto, path: Path) -> Path:
    save_model(model, path)
    return path


def with_props(model: onnx.ModelProto, **changes: str) -> onnx.ModelProto:
    """A copy whose mmqn.<key> metadata_props are replaced (value None removes the key)."""
    props = {p.key: p.value for p in model.metadata_props}
    for key, value in changes.items():
        if value is None:
            props.pop(f"mmqn.{key}")
        else:
            props[f"mmqn.{key}"] = value
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    del copy.metadata_props[:]
    helper.set_model_props(copy, props)
    return copy


def refusal(path: Path, contract: ExpectedContract = PAPER_CONTRACT) -> str:
    with pytest.raises(ModelError) as caught:
        check_model_file(path, contract)
    message = str(caught.value)
    assert str(path) in message, message
    return message
