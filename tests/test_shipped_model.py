"""The model in models/ loads under the controller's default config, probe included."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.perception.readings import BatteryReading, DepthReading, RangeReading, Readings
from controller.policy.onnx_policy import QPolicy

MODEL = Path(__file__).resolve().parents[1] / "models" / "mmqn.onnx"


def test_the_shipped_model_meets_the_default_contract_and_drives():
    config = ControllerConfig()
    policy = QPolicy.load(MODEL, config.expected_contract())
    assert policy.metadata.memory_frames == 5 and policy.metadata.control_period_s == config.control_period_s
    controller = Controller(config, policy, np.random.default_rng(0), 0.0)
    depth = np.full((480, 640), 2.5, dtype=np.float32)
    ir = np.array([np.inf, np.inf, np.inf], dtype=np.float32)
    for k in range(3):
        t = 0.2 * k
        command = controller.step(Readings(DepthReading(depth, t), RangeReading(ir, t),
                                           BatteryReading(0.9, False, -1.0, t)), t)
    assert np.isfinite(command.linear) and np.isfinite(command.angular) and command.action is not None
