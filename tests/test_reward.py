"""The reward's distance: which columns count as "closer than 0.5 m"."""

from __future__ import annotations

import numpy as np
import pytest

from controller.actions import FORWARD
from controller.learning.reward import RewardConfig, nearest_obstacle, reward


def _ranges(close_column: int, close: float = 0.3) -> np.ndarray:
    ranges = np.full(80, 3.0, dtype=np.float32)
    ranges[close_column] = close
    return ranges


def test_the_whole_view_counts_by_default():
    cfg = RewardConfig()
    assert cfg.proximity_columns == (0, 80)
    assert nearest_obstacle(_ranges(5), cfg) == pytest.approx(0.3)
    assert reward(FORWARD, nearest_obstacle(_ranges(5), cfg), False, cfg) == cfg.obstacle_penalty


def test_ahead_only_ignores_a_wall_at_the_side_and_not_one_ahead():
    cfg = RewardConfig(proximity_columns=(20, 60))
    assert nearest_obstacle(_ranges(5), cfg) == pytest.approx(3.0)
    assert reward(FORWARD, nearest_obstacle(_ranges(5), cfg), False, cfg) == cfg.forward_reward
    assert nearest_obstacle(_ranges(20), cfg) == pytest.approx(0.3)      # first column of the section
    assert nearest_obstacle(_ranges(60), cfg) == pytest.approx(3.0)      # end exclusive


@pytest.mark.parametrize("columns", [(60, 20), (5, 5), (-1, 10), (0.5, 10), (True, 10), (1, 2, 3), [0, 80]])
def test_bad_columns_are_refused_by_name(columns):
    with pytest.raises(ValueError, match="proximity_columns"):
        RewardConfig(proximity_columns=columns)


def test_columns_beyond_the_perception_are_refused():
    with pytest.raises(ValueError, match=r"proximity_columns = \(0, 90\).*<= 80"):
        nearest_obstacle(np.ones(80, np.float32), RewardConfig(proximity_columns=(0, 90)))


def test_training_config_carries_the_columns_into_the_env():
    from training.config import TrainConfig, TrainConfigError
    from training.train import env_config

    config = TrainConfig(proximity_columns=(20, 60))
    assert env_config(config).reward == RewardConfig(proximity_columns=(20, 60))
    assert TrainConfig.from_json(config.to_json()) == config
    old = config.to_json().replace(', "proximity_columns": [20, 60]', "")   # a run saved before the field
    assert TrainConfig.from_json(old).proximity_columns == (0, 80)
    with pytest.raises(TrainConfigError, match="proximity_columns"):
        TrainConfig(proximity_columns=(0, 81))


def test_a_side_distance_penalises_only_what_the_body_would_clip():
    cfg = RewardConfig(proximity_columns=(20, 60), side_distance=0.35)
    assert nearest_obstacle(_ranges(5, 0.4), cfg) >= cfg.obstacle_distance         # 0.4 m at the side: fine
    assert nearest_obstacle(_ranges(75, 0.3), cfg) < cfg.obstacle_distance          # 0.3 m at the side: too close
    assert nearest_obstacle(_ranges(75, 0.3), cfg) == pytest.approx(0.3 * 0.5 / 0.35)
    assert nearest_obstacle(_ranges(30, 0.45), cfg) == pytest.approx(0.45)          # ahead: the paper's 0.5 m
    whole = RewardConfig(side_distance=0.35)                                        # no side columns: no change
    assert nearest_obstacle(_ranges(5, 0.4), whole) == pytest.approx(0.4)
    for bad in (-0.1, 0.6, float("nan")):
        with pytest.raises(ValueError, match="side_distance"):
            RewardConfig(side_distance=bad)


def test_new_ground_adds_its_reward_per_cell_and_a_contact_earns_none():
    cfg = RewardConfig(new_cell_reward=0.5)
    free, close = 3.0, 0.3
    assert reward(FORWARD, free, False, cfg, new_cells=2) == pytest.approx(cfg.forward_reward + 1.0)
    assert reward(FORWARD, free, False, cfg) == cfg.forward_reward                   # old ground: the paper's
    assert reward(FORWARD, close, False, cfg, new_cells=1) == pytest.approx(cfg.obstacle_penalty + 0.5)
    assert reward(0, free, False, cfg, new_cells=1) == pytest.approx(cfg.turn_penalty + 0.5)
    assert reward(FORWARD, free, True, cfg, new_cells=3) == cfg.collision_penalty
    assert reward(FORWARD, free, False, RewardConfig(), new_cells=3) == RewardConfig().forward_reward
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="new_cell_reward"):
            RewardConfig(new_cell_reward=bad)


def test_the_env_pays_for_each_cell_first_visited_and_training_carries_the_value():
    from hil_sim.world.env import EnvConfig, ExplorationEnv
    from training.config import TrainConfig, TrainConfigError
    from training.train import env_config

    def rewards(cfg: RewardConfig) -> tuple[list[float], list[int]]:
        """Forward from the map's start, the same seed: the rewards and the cells first visited each step."""
        env = ExplorationEnv(EnvConfig(max_episode_steps=50, reward=cfg, random_start=False))
        try:
            env.reset(seed=0, options={"family": "rooms", "map_seed": 10_000})
            out, new = [], []
            for _ in range(6):
                before = int(env.coverage.visited.sum())
                out.append(env.step(FORWARD)[1])
                new.append(int(env.coverage.visited.sum()) - before)
            return out, new
        finally:
            env.close()

    paper, new = rewards(RewardConfig())
    novel, same = rewards(RewardConfig(new_cell_reward=0.5))
    assert same == new and sum(new) > 0                      # the start faces open floor for a few steps
    assert novel == pytest.approx([r + 0.5 * n for r, n in zip(paper, new, strict=False)])
    config = TrainConfig(new_cell_reward=0.5)
    assert env_config(config).reward.new_cell_reward == 0.5
    old = config.to_json().replace(', "new_cell_reward": 0.5', "")          # a run saved before the field
    assert TrainConfig.from_json(old).new_cell_reward == 0.0
    with pytest.raises(TrainConfigError, match="new_cell_reward"):
        TrainConfig(new_cell_reward=-1.0)


def test_learning_on_the_robot_uses_the_reward_the_model_was_trained_with():
    from controller.learning.reward import trained_reward
    from training.config import TrainConfig

    ahead = TrainConfig(proximity_columns=(20, 60), side_distance=0.35, new_cell_reward=0.5).to_json()
    assert trained_reward(ahead) == RewardConfig(proximity_columns=(20, 60), side_distance=0.35)   # no map on the robot
    assert trained_reward(TrainConfig().to_json()) == RewardConfig()
    assert trained_reward('{"gamma": 0.99}') == RewardConfig()          # a model from before the fields
    assert trained_reward("not json") == RewardConfig()
    with pytest.raises(ValueError, match="proximity_columns"):
        trained_reward('{"proximity_columns": [60, 20]}')


def test_the_learning_core_takes_the_models_reward_unless_told(tmp_path):
    import json
    import logging

    import onnx

    from controller.core.config import ControllerConfig
    from controller.learning.learning_core import LearningCore, OnlineConfig
    from controller.policy.model_file import read_weights
    from controller.policy.onnx_policy import QPolicy
    from tests.controller_fixtures import write_model

    config = ControllerConfig()
    path = write_model(tmp_path / "m.onnx", training_config=json.dumps({"proximity_columns": [20, 60]}))
    policy = QPolicy.load(path, config.expected_contract())
    weights = read_weights(onnx.load(str(path)), path)
    core = LearningCore(OnlineConfig(), config, policy, weights, lambda *a: None, logging.getLogger("t"))
    assert core.reward == RewardConfig(proximity_columns=(20, 60))
    told = LearningCore(OnlineConfig(reward=RewardConfig()), config, policy, weights, lambda *a: None,
                        logging.getLogger("t"))
    assert told.reward == RewardConfig()
