"""The control step's cost while the online learner works beside it (bench/learning_bench.py):
the real OnlineRuntime and Controller on the paper's network, a random model, synthetic frames."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.random_model import write_random_model
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.learning.learning_core import OnlineConfig
from controller.learning.runtime import OnlineRuntime
from controller.perception.readings import BatteryReading, DepthReading, RangeReading, Readings
from controller.policy.onnx_policy import QPolicy


def measure_learning_step(steps: int = 1000, rate_hz: float = 50.0, hidden: tuple[int, ...] = (512, 256),
                          seed: int = 0, block: int = 100) -> dict[str, Any]:
    """Control-thread time of runtime.step (everything the control loop pays) with learning off
    and on, the paper's network, 80 x 60 frames, at `rate_hz` (faster than the robot's 5 Hz,
    so the worker is busy: a worst case). One runtime alternates blocks of `block` steps with
    learning off and on, so both see the same machine load (this one is shared); the first
    tenth of each block is dropped (the worker drains or wakes). p99 is the median of the
    blocks' p99s, as controller_bench.py's blockwise_p99."""
    config = ControllerConfig(learning=True)
    contract = config.expected_contract()
    rng = np.random.default_rng(seed)
    times: dict[bool, list[np.ndarray]] = {False: [], True: []}
    period = 1.0 / rate_hz
    with tempfile.TemporaryDirectory() as tmp:
        weights = write_random_model(Path(tmp) / "m.onnx", config, hidden, seed,
                                     training_config=json.dumps({"bench": True}))
        policy = QPolicy.load(Path(tmp) / "m.onnx", contract)
    runtime = OnlineRuntime(OnlineConfig(learning_starts=64, swap_every=10 ** 9), config, policy, weights)
    controller = Controller(config, policy, np.random.default_rng(seed), 0.0)
    runtime.attach(controller)
    ir = np.full(3, np.inf, np.float32)
    k = 0
    try:
        for b in range(max(2, steps // block)):
            learning = b % 2 == 1
            controller.learning = learning
            block_times = []
            for _ in range(block):
                t = k * period
                depth = rng.uniform(0.6, 4.0, (60, 80)).astype(np.float32)
                readings = Readings(DepthReading(depth, t), RangeReading(ir, t), BatteryReading(0.9, False, -1.0, t))
                started = time.perf_counter()
                runtime.step(readings, t)
                block_times.append(time.perf_counter() - started)
                k += 1
                time.sleep(max(0.0, period - (time.perf_counter() - started)))
            times[learning].append(np.array(block_times[block // 10:]) * 1e6)
    finally:
        updates = runtime.core.counters["updates"]
        runtime.close(save=False)
    results: dict[str, Any] = {"steps": k, "rate_hz": rate_hz, "hidden": list(hidden), "updates": updates}
    for learning, blocks in times.items():
        results["learning" if learning else "not_learning"] = {
            "p50_us": float(np.median(np.concatenate(blocks))),
            "p99_us": float(np.median([np.percentile(x, 99) for x in blocks]))}
    results["p99_ratio"] = results["learning"]["p99_us"] / results["not_learning"]["p99_us"]
    return results
