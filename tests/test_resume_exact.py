"""Exact resume (docs/design.md §7; docs/online_learning.md): 2,000 steps straight == 1,000, checkpoint, a fresh
controller and runtime from it, 1,000 more: the same actions, weights, Adam state, ε, replay.

On the runtime's deterministic mode (`synchronous=True`): updates applied before the next step,
swaps at fixed update counts. The robot runs the asynchronous mode, whose update timing
depends on the machine's load, so exactness is defined on this one (docs/online_learning.md).
The network is the paper's (400 -> 512 -> 256 -> 3, random weights): about 15 s here. The inputs come
from a seeded closed-loop toy world (ToyWorld)
that the test keeps running across the checkpoint, as the real world goes on while a robot
restarts; it has fault gaps (the camera goes silent) in both halves and a pause of learning in
the second, so episode boundaries fall on both sides.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.checkpoint.store import CheckpointStore
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.learning.learning_core import OnlineConfig
from controller.learning.model_swap import SwapConfig
from controller.learning.runtime import OnlineRuntime
from controller.perception.readings import BatteryReading, BumperReading, DepthReading, RangeReading, Readings
from controller.policy.contract import check_model_file
from controller.policy.model_file import read_weights
from controller.policy.onnx_policy import EpsilonSchedule, QPolicy
from tests.controller_fixtures import write_model

PERIOD = 0.2
CONFIG = ControllerConfig(learning=True)
# ε anneals across the checkpoint; swaps, target syncs and trials (turns of both models) fall on both sides.
ONLINE = OnlineConfig(learning_starts=100, swap_every=150, target_update_every=200,
                      epsilon=EpsilonSchedule(1.0, 0.1, 1500),
                      swap=SwapConfig(shadow_size=64, block=10, trial=160, early_after=80))


class ToyWorld:
    """The robot faces a wall `ahead` metres away; forward brings it closer, a turn may face a
    new one (drawn from the world's RNG). The bumper presses below 0.2 m; the depth camera is
    silent for a few steps (a fault: SAFE_STOP). Numpy only, closed loop, seeded."""

    def __init__(self, seed: int, silent: tuple[range, ...] = (range(600, 606), range(1400, 1403))) -> None:
        self.rng = np.random.default_rng(seed)
        self.ahead, self.k, self.silent = 3.0, 0, silent
        self.profile = self.rng.uniform(0.0, 1.0, 80).astype(np.float32)

    @property
    def now(self) -> float:
        return self.k * PERIOD

    def readings(self) -> Readings:
        t = self.now
        depth = np.clip(self.ahead + self.profile + self.rng.normal(0, 0.02, (60, 80)), 0.3, 6.0).astype(np.float32)
        ir = np.array([np.inf, self.ahead if self.ahead < 0.8 else np.inf, np.inf], dtype=np.float32)
        gap = any(self.k in r for r in self.silent)
        return Readings(None if gap else DepthReading(depth, t), RangeReading(ir, t),
                        BatteryReading(0.9, False, -1.0, t), None, BumperReading(bool(self.ahead < 0.2), t))

    def act(self, linear: float, angular: float) -> None:
        if linear > 0:
            self.ahead = max(0.1, self.ahead - linear * PERIOD)
        elif linear < 0:
            self.ahead -= linear * PERIOD
        if angular != 0.0 and self.rng.random() < 0.3:
            self.ahead = float(self.rng.uniform(0.3, 4.0))
            self.profile = self.rng.uniform(0.0, 1.0, 80).astype(np.float32)
        self.k += 1


def start(model, world: ToyWorld, seed: int, store: CheckpointStore | None = None, online=ONLINE,
          config=CONFIG, synchronous=True):
    policy = QPolicy.load(model, config.expected_contract())
    weights = read_weights(check_model_file(model, config.expected_contract())[0])
    controller = Controller(config, policy, np.random.default_rng(seed), world.now)
    runtime = OnlineRuntime(online, config, policy, weights, store=store, synchronous=synchronous)
    runtime.attach(controller)
    return runtime, controller


PAUSED = range(1200, 1250)     # learning paused (a service call), then resumed


def run(runtime: OnlineRuntime, world: ToyWorld, steps: int, pauses: range | None = PAUSED) -> list:
    actions = []
    for _ in range(steps):
        if pauses is not None:
            runtime.controller.learning = world.k not in pauses
        command = runtime.step(world.readings(), world.now)
        actions.append((command.action, command.reason))
        world.act(command.linear, command.angular)
    return actions


def assert_same_arrays(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys(), what
    for key, value in a.items():
        assert np.array_equal(value, b[key]), f"{what}: {key} differs"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("m") / "small.onnx", CONFIG, hidden=(512, 256), seed=3)


@pytest.mark.slow    # about 15 s here: out of make test-fast
def test_resume_from_a_checkpoint_is_exact(model, tmp_path):
    straight, _ = start(model, ToyWorld(7), seed=1)
    actions_a = run(straight, ToyWorld(7), 2000)

    world = ToyWorld(7)

    store = CheckpointStore(tmp_path / "ckpt", straight.core.base.model_id, CONFIG.memory_frames)
    first, _ = start(model, world, seed=1, store=store)
    actions_b = run(first, world, 1000)
    path = first.request_checkpoint("test").result(timeout=30)
    assert path.name.startswith("ckpt-")
    loaded = store.load_latest()
    assert loaded is not None and loaded.path == path
    trial = loaded.meta["online"]["watch"]
    assert trial["on_trial"] and 0 < trial["turn"] < 2 * ONLINE.swap.pairs, f"no trial across the checkpoint: {trial}"
    # A different seed and a fresh process's objects: everything must come from the checkpoint.
    second, controller = start(model, world, seed=12345, store=store)
    assert second.restore(loaded, exact=True)
    actions_b += run(second, world, 1000)

    assert actions_a == actions_b
    a, b = straight.core, second.core
    assert a.counters == b.counters
    assert a.counters["swaps"] >= 2 and a.counters["updates"] > 1500 and a.counters["episodes"] >= 4, a.counters
    assert_same_arrays(a.learner.get_state(), b.learner.get_state(), "learner (online, target, Adam)")
    assert_same_arrays(a.replay.get_state(), b.replay.get_state(), "replay")
    assert_same_arrays(a.watch.get_state()[0], b.watch.get_state()[0], "trial")
    assert a.watch.get_state()[1] == b.watch.get_state()[1] and a.good_at == b.good_at
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    assert straight.controller.steps == controller.steps
    assert straight.controller._epsilon() == controller._epsilon()
    assert straight.controller.rng.bit_generator.state == controller.rng.bit_generator.state
    assert straight.controller.policy.model_id == controller.policy.model_id
    assert_same_arrays(straight.controller.get_state()[0], controller.get_state()[0], "controller state")
