"""Training with a place input (issue 16): the pipeline's visits from drifted odometry, the
replay's per-step extra, the visit reward, a seeded run, export declaring the input, eval."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.core.config import ControllerConfig
from controller.learning.replay import FrameReplay
from controller.learning.reward import RewardConfig, reward, trained_reward, visit_bonus
from controller.navigation.odometry import Pose
from controller.navigation.visits import VisitConfig, VisitMemory
from controller.policy.contract import ModelError, declared_metadata
from controller.policy.onnx_policy import QPolicy
from controller.policy.place_input import PlaceInput
from hil_sim.world.env import EnvConfig, ExplorationEnv
from hil_sim.world.odometry import OdomDrift, OdomDriftConfig
from training.config import TrainConfig, TrainConfigError
from training.export import export, load_run
from training.pipeline import ObservationPipeline
from training.train import train

PLACE = PlaceInput(cells=5)
TINY = TrainConfig(total_steps=240, learning_starts=64, batch_size=32, replay_size=500, hidden=(16, 8),
                   eval_every=0, checkpoint_every=100, max_episode_steps=90, families=("rooms", "cluttered"),
                   place_cells=5, visit_reward=1.0)


# -- config and reward -------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,needle", [
    ({"place_cells": 4}, "place_cells"), ({"place_cells": 33}, "place_cells"), ({"place_cells": -1}, "place_cells"),
    ({"visit_reward": 1.0}, "cannot see"), ({"place_cells": 9, "visit_reward": -1.0}, "visit_reward"),
    ({"place_cells": 9, "visit_reward": math.nan}, "visit_reward"), ({"odom_drift": 101.0}, "odom_drift"),
])
def test_bad_place_settings_are_refused_by_name(kwargs, needle):
    with pytest.raises(TrainConfigError, match=needle):
        TrainConfig(**kwargs)


def test_the_place_input_follows_the_config_into_the_contract():
    assert TrainConfig().place_input is None and TrainConfig().controller_config().place_input is None
    cfg = TrainConfig(place_cells=9)
    assert cfg.place_input == PlaceInput(cells=9)
    assert cfg.controller_config().expected_contract().width == 5 * 80 + 81
    assert TrainConfig.from_json(cfg.to_json()) == cfg


def test_the_visit_bonus_pays_new_ground_only_and_never_on_contact():
    cfg = RewardConfig(visit_reward=0.5)
    assert visit_bonus(0.0, cfg) == 0.5 and visit_bonus(0.4, cfg) == pytest.approx(0.3)
    assert visit_bonus(1.0, cfg) == 0.0 and visit_bonus(7.0, cfg) == 0.0 and visit_bonus(None, cfg) == 0.0
    assert visit_bonus(0.0, RewardConfig()) == 0.0
    assert reward(2, 2.0, False, cfg, visit_weight=0.0) == pytest.approx(0.2 + 0.5)
    assert reward(0, 0.3, False, cfg, visit_weight=0.0) == pytest.approx(-1.0 + 0.5)
    assert reward(2, 2.0, True, cfg, visit_weight=0.0) == cfg.collision_penalty
    with pytest.raises(ValueError, match="visit_reward"):
        RewardConfig(visit_reward=-0.1)


def test_the_robot_learns_with_the_visit_reward_it_was_trained_with():
    assert trained_reward(TrainConfig(place_cells=9, visit_reward=0.7).to_json()).visit_reward == 0.7
    assert trained_reward(TrainConfig().to_json()).visit_reward == 0.0
    assert trained_reward('{"proximity_columns": [20, 60]}').visit_reward == 0.0   # older models


# -- the replay's extra ------------------------------------------------------------------------

def test_each_state_ends_with_its_newest_frames_extra_and_round_trips():
    replay = FrameReplay(50, 3, columns=4, extra_width=2)
    replay.start_episode(np.zeros(4), np.array([0.0, 0.5]))
    for k in range(1, 30):
        replay.add(k % 3, float(k), np.full(4, k, dtype=np.float32), False, np.array([k, -k], dtype=np.float32))
    batch = replay.sample(64, np.random.default_rng(0))
    for states in (batch.states, batch.next_states):
        k = states[:, 3 * 4 - 1]          # the newest frame's value: its step k
        expected = np.stack([k, np.where(k == 0, 0.5, -k)], axis=1)
        np.testing.assert_array_equal(states[:, -2:], expected)
    again = FrameReplay(50, 3, columns=4, extra_width=2)
    again.set_state(replay.get_state())
    np.testing.assert_array_equal(again.sample(8, np.random.default_rng(1)).states,
                                  replay.sample(8, np.random.default_rng(1)).states)


def test_an_extra_of_the_wrong_width_or_a_saved_replay_of_another_is_refused():
    replay = FrameReplay(10, 0, columns=4, extra_width=2)
    with pytest.raises(ValueError, match="extra"):
        replay.start_episode(np.zeros(4))
    replay.start_episode(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        replay.add(0, 0.0, np.zeros(4), False, np.zeros(3))
    plain = FrameReplay(10, 0, columns=4)
    with pytest.raises(ValueError, match="expected none"):
        plain.start_episode(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="place input 0 wide: expected 2"):
        replay.set_state(plain.get_state())
    with pytest.raises(ValueError, match="place input 2 wide: expected 0"):
        plain.set_state(replay.get_state())
    with pytest.raises(ValueError, match="extra_width"):
        FrameReplay(10, 0, extra_width=-1)


# -- the pipeline ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def env():
    e = ExplorationEnv(EnvConfig(families=("rooms",), map_seeds=range(3, 4), max_episode_steps=400))
    yield e
    e.close()


def _drive(env, pipeline, steps, seed=4):
    obs, info = env.reset(seed=seed)
    pipeline.reset(obs, info["pose"], seed)
    poses, states = [info["pose"]], [pipeline.state]
    for k in range(steps):
        obs, _, _, _, info = env.step(2 if k % 9 else 0)
        pipeline.step(obs, info["pose"])
        poses.append(info["pose"])
        states.append(pipeline.state)
    return np.array(poses), np.array(states)


def test_the_crop_is_the_visit_memorys_at_the_drifted_odometry(env):
    controller = ControllerConfig(place_input=PLACE)
    pipeline = ObservationPipeline(5, controller, env.config.world.ir.max_range, OdomDriftConfig(scale=3.0))
    poses, states = _drive(env, pipeline, 60)
    assert states.shape == (61, 400 + 25) and states.dtype == np.float32
    # the same by hand: OdomDrift from the same seed, the same visits, summed odometer
    drift = OdomDrift(OdomDriftConfig(scale=3.0), tuple(poses[0]), 0.0, np.random.default_rng(4))
    memory, driven, t = VisitMemory(VisitConfig.from_place_input(PLACE)), 0.0, 0.0
    for k, true in enumerate(poses):
        if k:
            t += controller.control_period_s
            before = drift.pose
            after = drift.advance(t, tuple(true))
            driven += math.hypot(after[0] - before[0], after[1] - before[1])
        memory.visit(Pose(*drift.pose), t, driven)
        np.testing.assert_array_equal(states[k, 400:], memory.crop(Pose(*drift.pose), t, driven))
    assert pipeline.odom_pose == drift.pose
    assert math.dist(pipeline.odom_pose[:2], (0.0, 0.0)) > 0.1     # the odom frame: the start is its origin
    np.testing.assert_array_equal(states[:, :400], _drive(env, ObservationPipeline(
        5, ControllerConfig(), env.config.world.ir.max_range), 60)[1])   # the stack is the frames-only one


def test_new_ground_reads_weight_zero_and_a_pipeline_without_a_pose_is_refused(env):
    pipeline = ObservationPipeline(0, ControllerConfig(memory_frames=0, place_input=PLACE), 2.0)
    obs, info = env.reset(seed=1)
    pipeline.reset(obs, info["pose"], 1)
    assert pipeline.visit_weight == 0.0 and pipeline.place is not None and pipeline.place.max() == 0.5
    obs, *_ = env.step(0)
    with pytest.raises(ValueError, match="true pose"):
        pipeline.step(obs)
    plain = ObservationPipeline(0, ControllerConfig(memory_frames=0), 2.0)
    plain.reset(obs)
    assert plain.place is None and plain.visit_weight is None and plain.state.shape == (80,)


# -- a run, its export, its evaluation ---------------------------------------------------------

@pytest.fixture(scope="module")
def place_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "place"
    train(TINY, run, progress=False)
    return run


def test_a_seeded_run_with_a_place_input_repeats_and_its_replay_holds_the_crops(place_run, tmp_path):
    train(TINY, tmp_path / "again", progress=False)
    config, q1, replay = load_run(place_run)
    _, q2, _ = load_run(tmp_path / "again")
    assert config == TINY and replay.extra_width == 25
    for a, b in zip(q1.numpy_weights(), q2.numpy_weights(), strict=True):
        np.testing.assert_array_equal(a[0], b[0])
    crops = replay.extras[:min(replay.next_index, replay.capacity)]
    assert crops.min() >= 0.0 and crops.max() < 1.0 and (crops > 0).any()


def test_the_export_declares_its_place_input_and_the_controller_checks_it(place_run, tmp_path):
    report = export(place_run, tmp_path / "p.onnx")
    assert declared_metadata(tmp_path / "p.onnx").place == PLACE
    policy = QPolicy.load(tmp_path / "p.onnx", ControllerConfig(place_input=PLACE).expected_contract())
    assert policy.metadata.model_id == report.model_id
    with pytest.raises(ModelError, match="place_input"):
        QPolicy.load(tmp_path / "p.onnx", ControllerConfig().expected_contract())


def test_eval_feeds_a_model_the_place_input_it_declares(place_run, tmp_path):
    from training.eval_policies import evaluate, onnx_candidate

    export(place_run, tmp_path / "p.onnx")
    candidate = onnx_candidate(tmp_path / "p.onnx")
    assert candidate.place_input == PLACE and "place 5x5" in candidate.name
    rows = evaluate([candidate], episodes=1, steps=30, families=("rooms",), map_seeds=range(10040, 10041))
    assert len(rows) == 2 and all(0.0 < r["coverage"] <= 1.0 for r in rows)


@pytest.mark.parametrize("args,needle", [
    (("eval", "--first-map-seed", "5", "--episodes", "1"), "--first-map-seed 5: expected a held-out seed"),
    (("eval", "--first-map-seed", "10095", "--episodes", "10"), "[10000, 10090]"),
    (("eval", "--no-baselines", "--episodes", "1"), "--no-baselines with no model"),
    (("train", "--visit-reward", "1.0", "--steps", "10"), "visit_reward"),
    (("train", "--place-cells", "8", "--steps", "10"), "place_cells"),
])
def test_bad_place_and_validation_flags_are_one_clear_line(args, needle, tmp_path):
    from tests.test_cli import mmqn

    out = mmqn(*args, "--out", str(tmp_path / "out"))
    assert out.returncode == 2, out.stdout + out.stderr
    assert needle in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "out").exists()


def test_the_in_process_harnesses_feed_a_place_model_drifted_odometry(place_run, tmp_path):
    """mmqn eval --long-run and mmqn adapt drive Controller.step in process: a model with a place
    input must get odometry there (else it would see zeros all run)."""
    from controller.core.controller import Controller
    from training.long_run import drive

    export(place_run, tmp_path / "p.onnx")
    config = ControllerConfig(place_input=PLACE)
    policy = QPolicy.load(tmp_path / "p.onnx", config.expected_contract())
    env = ExplorationEnv(EnvConfig(families=("rooms",), map_seeds=range(10040, 10041), max_episode_steps=60))
    try:
        env.reset(seed=3)
        controller = Controller(config, policy, np.random.default_rng(0), env.world.time)
        odom = OdomDrift(OdomDriftConfig(), env.world.pose(), env.world.time, np.random.default_rng(1))
        drive(env.world, controller, 40, np.random.default_rng(2), env.coverage, odom)
        feed = controller.place_feed
        assert feed is not None and feed.crop.max() > 0.0 and feed.driven_m >= 0.0
        assert "zeros" not in str(controller.diagnostics(env.world.time).get("place_input", ""))
    finally:
        env.close()


def test_the_sweep_takes_the_place_and_commitment_variants(tmp_path):
    from tests.test_cli import mmqn

    bad = mmqn("sweep", "--visit-reward", "1.0", "--memory", "0", "--seeds", "0", "--steps", "10",
               "--out", str(tmp_path / "s"))
    assert bad.returncode == 2 and "visit_reward" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "s" / "m0_s0").exists()
