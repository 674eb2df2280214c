"""The gymnasium env: checkers, seeded reproducibility, episodes, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import hil_sim
from controller.policy.reactive import ReactivePolicy
from hil_sim.world.config import ConfigError, WorldConfig
from hil_sim.world.env import EnvConfig, ExplorationEnv


def small_env(**kwargs) -> ExplorationEnv:
    return ExplorationEnv(EnvConfig(max_episode_steps=kwargs.pop("steps", 200), **kwargs))


def test_registered_and_made_by_id():
    env = gym.make(hil_sim.ENV_ID)
    try:
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        assert {"collisions", "coverage", "pose"} <= set(info)
    finally:
        env.close()


def test_gymnasium_env_checker_passes_without_warnings():
    from gymnasium.utils.env_checker import check_env

    env = small_env()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_stable_baselines3_env_checker_passes():
    """SB3's checker passes; its one advice is about the 60 x 80 depth shape, which the
    env's contract fixes (docs/world.md; the training code feeds the perception vector, not the
    image, to SB3)."""
    from stable_baselines3.common.env_checker import check_env

    env = small_env()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, warn=True)
    finally:
        env.close()
    others = [str(w.message) for w in caught if "unconventional shape" not in str(w.message)]
    assert others == []


def rollout(seed: int, steps: int = 60):
    env = small_env()
    try:
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        trace = [obs["depth"].copy(), obs["ir"].copy(), info["pose"].copy()]
        rewards = []
        for a in rng.integers(0, 3, size=steps):
            obs, r, term, trunc, info = env.step(int(a))
            trace += [obs["depth"].copy(), obs["ir"].copy(), info["pose"].copy()]
            rewards.append(r)
        return trace, rewards, info
    finally:
        env.close()


def test_seeded_reset_is_reproducible_and_seeds_differ():
    a, ra, ia = rollout(11)
    b, rb, ib = rollout(11)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=False)) and ra == rb
    assert (ia["map_family"], ia["map_seed"]) == (ib["map_family"], ib["map_seed"])
    assert ia["coverage"] == ib["coverage"]
    c, _, _ = rollout(12)
    assert not all(np.array_equal(x, y) for x, y in zip(a[:3], c[:3], strict=False))


def test_observation_encodes_no_return_as_zero():
    env = small_env()
    try:
        obs, _ = env.reset(seed=0)
        depth = obs["depth"]
        assert np.isfinite(depth).all()
        valid = depth[depth > 0]
        assert ((valid >= 0.5) & (valid <= 5.0)).all()
    finally:
        env.close()


def test_reactive_episode_explores_with_few_collisions():
    env = ExplorationEnv(EnvConfig(families=("rooms",), map_seeds=range(10_000, 10_001), max_episode_steps=600))
    policy = ReactivePolicy()
    try:
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(policy.act(env.perceive(obs).ranges))
            done = term or trunc
        assert info["steps"] == 600
        assert info["coverage"] > 0.05
        assert info["seen"] >= info["coverage"] * 0.5
        assert info["collisions"] <= 10
    finally:
        env.close()


def test_terminate_on_collision_and_truncation():
    env = ExplorationEnv(EnvConfig(families=("rooms",), terminate_on_collision=True, max_episode_steps=400))
    try:
        env.reset(seed=1)
        for _ in range(400):
            _, r, term, trunc, info = env.step(2)  # always forward: it must hit something
            if term:
                assert info["in_contact"] and r == env.config.reward.collision_penalty
                break
        else:
            pytest.fail("driving straight for 80 s never touched anything")
    finally:
        env.close()
    env = small_env(steps=5)
    try:
        env.reset(seed=0)
        flags = [env.step(0)[3] for _ in range(5)]
        assert flags == [False] * 4 + [True]
    finally:
        env.close()


def test_reward_signs():
    env = small_env()
    try:
        env.reset(seed=0, options={"family": "rooms", "map_seed": 10_000})
        _, r_turn, *_ = env.step(0)
        assert r_turn in (env.config.reward.turn_penalty, env.config.reward.obstacle_penalty)
    finally:
        env.close()


def test_bad_actions_and_options_are_named():
    env = small_env()
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="action = 3"):
            env.step(3)
        with pytest.raises(ConfigError, match="bogus"):
            env.reset(options={"bogus": 1})
    finally:
        env.close()


@pytest.mark.parametrize("kwargs,needle", [
    ({"families": ("castle",)}, "families"),
    ({"map_seeds": range(-5, 3)}, "map_seeds"),
    ({"max_episode_steps": 0}, "max_episode_steps"),
])
def test_bad_env_config_is_named(kwargs, needle):
    with pytest.raises(ConfigError, match=needle):
        EnvConfig(**kwargs)


def test_bad_seed_and_family_at_reset_are_named():
    from hil_sim.world.grid import MapError

    env = small_env()
    try:
        with pytest.raises(MapError, match="castle"):
            env.reset(seed=0, options={"family": "castle"})
        with pytest.raises(MapError, match="-4"):
            env.reset(seed=0, options={"map_seed": -4})
    finally:
        env.close()


def test_moving_obstacles_relocate():
    from dataclasses import replace

    from hil_sim.world.config import MovingObstacles
    from hil_sim.world.grid import MapConfig

    world = replace(WorldConfig(), map=MapConfig(movable_obstacles=3), moving=MovingObstacles(period_steps=5))
    env = ExplorationEnv(EnvConfig(world=world, families=("cluttered",), max_episode_steps=50))
    try:
        env.reset(seed=2)
        before = list(env.world.movable)
        assert len(before) == 3
        for _ in range(5):
            env.step(0)
        after = list(env.world.movable)
        assert after != before
    finally:
        env.close()
