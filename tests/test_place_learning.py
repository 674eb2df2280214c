"""Online learning with a place input (docs/online_learning.md): the replay stores each step's crop
beside its frame, the reward pays the visit bonus the model was trained with, and candidate
models declare the same place input."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from controller.actions import FORWARD
from controller.core.config import ControllerConfig
from controller.core.controller import Controller
from controller.learning.learning_core import LearningCore, OnlineConfig, largest_reward
from controller.learning.model_swap import SwapConfig, build_candidate
from controller.learning.reward import RewardConfig
from controller.learning.runtime import OnlineRuntime
from controller.policy.contract import check_model_file
from controller.policy.model_file import read_weights
from controller.policy.onnx_policy import PolicyConfig, QPolicy
from tests.controller_fixtures import write_model
from tests.test_place_feed import PERIOD, PLACE, path_pose, readings

CONFIG = ControllerConfig(place_input=PLACE, learning=True)
ONLINE = OnlineConfig(learning_starts=32, swap_every=10_000, target_update_every=50, swap=SwapConfig(shadow_size=16))
TRAINED = json.dumps({"visit_reward": 1.0, "proximity_columns": [0, 80]})


@pytest.fixture(scope="module")
def place_model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("m") / "place.onnx", CONFIG, hidden=(32, 16), seed=3,
                       training_config=TRAINED)


def start(model):
    policy = QPolicy.load(model, CONFIG.expected_contract())
    weights = read_weights(check_model_file(model, CONFIG.expected_contract())[0])
    controller = Controller(CONFIG, policy, np.random.default_rng(0), 0.0)
    runtime = OnlineRuntime(ONLINE, CONFIG, policy, weights, synchronous=True)
    runtime.attach(controller)
    return runtime, controller


def drive(runtime, controller, steps):
    """Each step's (crop fed, visit weight, action, newest scaled frame)."""
    seen = []
    for k in range(steps):
        t = k * PERIOD
        command = runtime.step(readings(t, path_pose(k)), t)
        s = controller.sample
        frame = controller.stack.state[-80:] * np.float32(controller.policy.metadata.observation_scale)
        seen.append((s.place.copy(), s.visit_weight, command.action, frame))
    return seen


def test_the_replay_keeps_each_steps_crop_and_pays_the_visit_bonus(place_model):
    runtime, controller = start(place_model)
    core = runtime.core
    assert core.reward.visit_reward == 1.0, "the model's trained visit reward"
    assert core.replay.extra_width == PLACE.width
    seen = drive(runtime, controller, 60)
    assert core.replay.next_index == 60 and core.counters["episodes"] == 1
    bonuses = []
    for k, (crop, _, action, frame) in enumerate(seen):
        assert np.array_equal(core.replay.extras[k], crop), f"step {k}: the crop stored is not the one fed"
        assert np.array_equal(core.replay.frames[k], frame)
        if k + 1 < len(seen):   # open space at 3 m: forward 0.2 or a turn -0.1, plus the bonus of where it led
            weight = seen[k + 1][1]
            assert weight is not None
            bonus = max(0.0, 1.0 - weight)
            base = RewardConfig().forward_reward if action == FORWARD else RewardConfig().turn_penalty
            assert core.replay.rewards[k] == pytest.approx(base + bonus, abs=1e-6)
            bonuses.append(bonus)
    assert 1.0 in bonuses and min(bonuses) < 0.05, "new cells pay the full bonus, a cell just visited almost none"
    batch = core.replay.sample(8, np.random.default_rng(0))
    assert batch.states.shape == (8, 481) and batch.next_states.shape == (8, 481)
    assert core.counters["updates"] > 0, "the learner trained on the wider states"


def test_learning_state_with_crops_round_trips(place_model):
    runtime, controller = start(place_model)
    drive(runtime, controller, 40)
    groups, meta = runtime.core.get_state()
    other = LearningCore(ONLINE, CONFIG, runtime.core.base, runtime._initial_weights, lambda p, r: None,
                         logging.getLogger("test"))
    other.set_state(groups, meta, exact=True)
    assert np.array_equal(other.replay.extras, runtime.core.replay.extras)
    assert np.array_equal(other.prev_state, runtime.core.prev_state) and other.prev_state.shape == (481,)


def test_candidates_declare_the_same_place_input(place_model):
    runtime, _ = start(place_model)
    core = runtime.core
    candidate = build_candidate(core.learner.online, core.base.metadata, core.contract, 7, PolicyConfig(),
                                logging.getLogger("test"))
    assert candidate.metadata.place == PLACE and candidate.width == 481 and candidate.place_width == 81


def test_the_q_bound_allows_for_the_visit_bonus_only_with_a_place_input():
    cfg = RewardConfig(visit_reward=3.0)
    assert largest_reward(cfg, place=True) == pytest.approx(3.2)    # forward 0.2 + 3.0
    assert largest_reward(cfg, place=False) == 2.0                  # the collision penalty, as before
    assert largest_reward(RewardConfig(), place=True) == 2.0
