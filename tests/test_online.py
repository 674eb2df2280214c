"""The online learning runtime (controller/online*.py): transitions, the worker, swaps,
rollbacks, checkpoints and their failures. The exact-resume proof is tests/test_resume_exact.py."""

from __future__ import annotations

import errno
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import controller.checkpoint.store as store_module
from bench.learning_step import measure_learning_step
from controller.checkpoint.store import CheckpointError, CheckpointStore
from controller.core.config import ControllerConfig
from controller.core.controller import StepSample
from controller.learning.learning_core import OnlineConfig, nearest_range
from controller.learning.model_swap import SwapConfig, shadow_evaluate, try_candidate
from controller.learning.reward import RewardConfig, reward
from controller.learning.runtime import OnlineRuntime
from controller.learning.trial import CANDIDATE, GOOD, PerformanceWatch
from controller.perception.fusion import PerceptionConfig, perceive
from tests.controller_fixtures import write_model
from tests.test_resume_exact import CONFIG, ToyWorld, run, start

SMALL = OnlineConfig(learning_starts=40, swap_every=60, target_update_every=50,
                     swap=SwapConfig(shadow_size=32, block=5, trial=100, early_after=40))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("m") / "small.onnx", CONFIG, hidden=(32, 16), seed=3)


def sample(frame_value: float | None, action: int | None, learning: bool = True, near: float = np.inf) -> StepSample:
    depth = np.full((60, 80), 3.0, np.float32)
    ir = np.array([np.inf, near, np.inf], np.float32)   # an IR reading under 0.5 m replaces its columns
    frame = None if frame_value is None else np.full(80, frame_value, np.float32)
    return StepSample(frame, action, depth, ir, False, False, False, learning)


def state(value: float) -> np.ndarray:
    return np.full(400, value, np.float32)


def test_transitions_use_the_envs_reward_and_break_at_gaps(model):
    runtime, _ = start(model, ToyWorld(0), seed=0, online=SMALL)
    core = runtime.core
    core.on_sample(sample(0.1, 2), state(0.1))                # start of an episode
    core.on_sample(sample(0.2, 0, near=0.4), state(0.2))      # forward led to 0.4 m (IR): the obstacle penalty
    assert core.replay.next_index == 2 and core.replay.rewards[0] == RewardConfig().obstacle_penalty
    core.on_sample(sample(None, None), None)                  # a fault: the episode ends
    core.on_sample(sample(0.3, 2), state(0.3))                # a new one starts
    core.on_sample(sample(0.4, None), state(0.4))             # backing off: the outcome counts, then a break
    core.on_sample(sample(0.5, 1), state(0.5))
    core.on_sample(sample(0.6, 1, learning=False), state(0.6))   # paused: nothing recorded
    assert core.counters["episodes"] == 3 and core.counters["transitions"] == 2
    assert core.replay.rewards[2] == np.float32(RewardConfig().forward_reward)   # float32 replay, numpy 1 or 2
    ep = core.replay.episode_start[:core.replay.next_index]
    assert list(ep) == [0, 0, 2, 2, 4]
    assert core.replay.frames[3][0] == np.float32(0.4)


def test_nearest_range_is_the_envs_unfiltered_fused_minimum():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.6, 4.0, (60, 80)).astype(np.float32)
    ir = np.array([np.inf, 0.3, np.nan], np.float32)
    cfg = PerceptionConfig()
    assert nearest_range(depth, ir, cfg, RewardConfig()) == float(perceive(depth, ir, cfg).ranges.min()) \
        == pytest.approx(0.3)
    assert reward(2, nearest_range(depth, ir, cfg, RewardConfig()), False, RewardConfig()) \
        == RewardConfig().obstacle_penalty
    # The left IR's 0.3 m is outside an ahead-only section; the centre's is inside it.
    ahead = RewardConfig(proximity_columns=(20, 60))
    assert nearest_range(depth, np.array([0.3, np.inf, np.nan], np.float32), cfg, ahead) > 0.5
    assert nearest_range(depth, ir, cfg, ahead) == pytest.approx(0.3)


def test_the_control_step_never_waits_for_the_learner(model):
    """An update that cannot finish until the test lets it: the control steps go on meanwhile,
    and the backlog they leave gets no updates. (How long a step takes while learning is a
    bench figure: 'control step p99 while learning', bench/learning_bench.py.)"""
    runtime, _ = start(model, ToyWorld(0), seed=0, online=SMALL, synchronous=False)
    slow, entered, release = runtime.core.learner.update, threading.Event(), threading.Event()

    def update(batch):
        entered.set()
        release.wait(60.0)        # held until the control thread has stepped on without it
        return slow(batch)

    runtime.core.learner.update = update
    world = ToyWorld(1)
    deadline = time.monotonic() + 60
    while not entered.is_set():    # until the worker is inside its first update
        assert time.monotonic() < deadline, "the learner never started an update"
        command = runtime.step(world.readings(), world.now)
        world.act(command.linear, command.angular)
    try:
        for _ in range(2 * SMALL.max_backlog + 10):
            command = runtime.step(world.readings(), world.now)
            world.act(command.linear, command.angular)
        held = not release.is_set()
    finally:
        release.set()
        runtime.close(save=False)
    assert held, "the update finished on its own: the test showed nothing"
    assert runtime.core.counters["skipped_updates"] > 0     # behind: the backlog got no updates


def test_swaps_reach_the_control_thread_between_steps(model):
    runtime, controller = start(model, ToyWorld(0), seed=0, online=SMALL, synchronous=False)
    base = controller.policy.model_id
    world = ToyWorld(2)
    deadline = time.monotonic() + 60
    while controller.policy.model_id == base and time.monotonic() < deadline:
        command = runtime.step(world.readings(), world.now)
        world.act(command.linear, command.angular)
        time.sleep(0.002)
    diagnostics = runtime.diagnostics(world.now)
    runtime.close(save=False)
    assert controller.policy.model_id != base, diagnostics["learner"]
    assert diagnostics["learner"]["swaps"] >= 1 and diagnostics["learner"]["state"] == "learning"
    assert diagnostics["learner"]["base_model_id"] == base and diagnostics["model_id"] == controller.policy.model_id


def test_bad_candidates_are_refused(model):
    runtime, controller = start(model, ToyWorld(0), seed=0, online=SMALL)
    run(runtime, ToyWorld(3), 80)
    core = runtime.core
    batch = core.shadow.batch()
    weights = [(w.copy(), b.copy()) for w, b in core.learner.online]
    args = (controller.policy, core.base.metadata, core.contract, 1, batch, 0.99)
    candidate, why = try_candidate(weights, *args, 1e-6, SwapConfig(), core.config.policy, core.log)
    assert candidate is None and "max |Q|" in why
    weights[0][0][0, 0] = np.nan
    candidate, why = try_candidate(weights, *args, 1e3, SwapConfig(), core.config.policy, core.log)
    assert candidate is None and "NaN" in why
    good = [(w.copy(), b.copy()) for w, b in core.learner.online]
    candidate, _ = try_candidate(good, *args, 1e3, SwapConfig(), core.config.policy, core.log)
    assert candidate is not None
    assert not shadow_evaluate(candidate, controller.policy, batch._replace(rewards=batch.rewards + 50), 0.99, 1e3,
                               SwapConfig(td_ratio=1.0, td_floor=0.01)).ok


def test_a_candidate_that_drives_worse_in_its_turns_is_rolled_back_early(model):
    runtime, controller = start(model, ToyWorld(0), seed=0, online=SMALL)
    run(runtime, ToyWorld(4), 60)
    core, cfg = runtime.core, SMALL.swap
    base = core.base.model_id
    for (w, _b) in core.learner.online:
        w *= 1.01                      # weights that differ from the base
    core._try_swap()
    candidate = controller.policy.model_id
    assert core.counters["swaps"] == 1 and candidate != base and core.watch.on_trial
    rng = np.random.default_rng(0)
    drivers = []
    while core.watch.on_trial:         # the candidate pushes into walls in its turns: -0.5 a step against 0.2
        drivers.append(controller.policy.model_id)
        arm = core.arm_of(controller.policy.model_id)
        core.observe((-0.5 if arm == CANDIDATE else 0.2) + rng.normal(0, 0.1), arm == CANDIDATE, False, arm)
    assert drivers[:2 * cfg.block] == [candidate] * cfg.block + [base] * cfg.block, "turns of block steps each"
    assert len(drivers) == cfg.early_after < cfg.trial, "rolled back at the first look, before the trial's end"
    assert core.counters["rollbacks"] == 1 and controller.policy.model_id == base and core.candidate is None
    assert "rolled back" in core.reason and "clearly worse" in core.reason
    assert all(np.array_equal(w, gw) for (w, _), (gw, _) in zip(core.learner.online, core.good_weights, strict=False))
    assert runtime.diagnostics(0.0)["learner"]["rollbacks"] == 1


def test_a_candidate_with_more_contacts_is_rolled_back_at_once(model):
    runtime, controller = start(model, ToyWorld(0), seed=0, online=SMALL)
    run(runtime, ToyWorld(4), 60)
    core = runtime.core
    for (w, _b) in core.learner.online:
        w *= 1.01
    core._try_swap()
    for _ in range(SMALL.swap.collision_rise + 1):
        core.observe(0.2, False, True, CANDIDATE)
    assert core.counters["rollbacks"] == 1 and controller.policy.model_id == core.base.model_id
    assert "contacts on trial: 3 driven by the candidate, 0 by the last good model" in core.reason


def trial_of(watch: PerformanceWatch, good: np.ndarray, loss: float) -> tuple[str, str, int]:
    """One trial on a recorded reward stream: step k earns good[k], less `loss` in the candidate's turns."""
    watch.swapped()
    for k, r in enumerate(good):
        arm = watch.driving
        watch.record(float(r) - (loss if arm == CANDIDATE else 0.0), False, False, arm)
        verdict = watch.verdict()
        if verdict is not None:
            return (*verdict, k + 1)
    raise AssertionError("the trial never ended")


def test_performance_watch_keeps_a_model_that_holds_up():
    cfg = SwapConfig(block=10, trial=200, early_after=100)
    watch = PerformanceWatch(cfg)
    rng = np.random.default_rng(1)
    outcome, why, steps = trial_of(watch, 0.05 + rng.normal(0, 0.02, cfg.trial), 0.0)
    assert (outcome, steps) == ("keep", cfg.trial) and not watch.on_trial, why
    assert watch.counts.sum(axis=0).tolist() == [cfg.trial // 2] * 2 and watch.driving == GOOD


def start_with_store(model, world: ToyWorld, directory) -> tuple[OnlineRuntime, object]:
    """A learning runtime (SMALL) on `world` whose checkpoints go to `directory`."""
    runtime, controller = start(model, world, seed=0, online=SMALL)
    runtime.store = CheckpointStore(directory, runtime.core.base.model_id, CONFIG.memory_frames)
    return runtime, controller


def test_pause_saves_a_checkpoint_and_driving_goes_on(model, tmp_path):
    world = ToyWorld(5)
    runtime, controller = start_with_store(model, world, tmp_path)
    run(runtime, world, 30)
    controller.learning = False            # ~/pause_learning
    commands = run(runtime, world, 5, pauses=None)
    assert all(action is not None for action, _ in commands)
    loaded = runtime.store.load_latest()
    assert loaded is not None and loaded.meta["runtime"]["reason"] == "learning paused"
    assert runtime.diagnostics(world.now)["learner"]["state"] == "paused"
    assert controller._epsilon() == 0.0


def test_unwritable_directory_and_full_disk_keep_the_robot_driving(model, tmp_path, monkeypatch):
    world = ToyWorld(6)
    runtime, _ = start(model, world, seed=0, online=SMALL)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    runtime.store = CheckpointStore(blocker / "ckpt", runtime.core.base.model_id, CONFIG.memory_frames)
    run(runtime, world, 10)
    future = runtime.request_checkpoint("test")
    assert isinstance(future.exception(), CheckpointError)
    assert "cannot save a checkpoint" in runtime.diagnostics(world.now)["learner"]["checkpoint_error"]
    assert all(a is not None for a, _ in run(runtime, world, 5))

    runtime.store = CheckpointStore(tmp_path / "ok", runtime.core.base.model_id, CONFIG.memory_frames)
    first = runtime.request_checkpoint("good").result()
    assert runtime.diagnostics(world.now)["learner"]["checkpoint_error"] == ""

    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store_module, "write_synced", full)
    assert "No space left" in str(runtime.request_checkpoint("full").exception())
    assert all(a is not None for a, _ in run(runtime, world, 5))
    monkeypatch.undo()
    assert runtime.store.load_latest().path == first           # nothing saved before is lost


def test_checkpoints_of_another_memory_size_or_model_are_skipped(model, tmp_path):
    world = ToyWorld(7)
    runtime, _ = start_with_store(model, world, tmp_path)
    run(runtime, world, 10)
    runtime.request_checkpoint("test").result()
    other = OnlineRuntime(SMALL, CONFIG, runtime.core.base, runtime._initial_weights,
                          store=CheckpointStore(tmp_path, "mmqn-another", CONFIG.memory_frames))
    assert other.load_latest() is None and other.status["skipped_checkpoints"] == 0   # the store logs why
    memory3 = CheckpointStore(tmp_path, runtime.core.base.model_id, 3)
    assert memory3.load_latest() is None


def test_a_real_restart_restores_learning_state_and_starts_a_new_episode(model, tmp_path):
    world = ToyWorld(8)
    runtime, controller = start_with_store(model, world, tmp_path)
    run(runtime, world, 100)
    runtime.request_checkpoint("test").result()
    fresh, fresh_controller = start(model, world, seed=99, online=SMALL)
    fresh.store = runtime.store
    assert fresh.restore(fresh.load_latest(), exact=False)
    assert fresh.core.counters == runtime.core.counters and fresh.core.prev_action is None
    assert fresh_controller.steps == controller.steps
    assert fresh_controller.rng.bit_generator.state == controller.rng.bit_generator.state
    assert fresh_controller.policy.model_id == controller.policy.model_id
    episodes = fresh.core.counters["episodes"]
    run(fresh, world, 3)
    assert fresh.core.counters["episodes"] == episodes + 1
    assert fresh.diagnostics(world.now)["learner"]["restored_from"].endswith(runtime.status["last_checkpoint"][-13:])


def test_a_checkpoint_that_does_not_fit_is_not_restored(model, tmp_path):
    world = ToyWorld(9)
    runtime, _ = start_with_store(model, world, tmp_path)
    run(runtime, world, 20)
    runtime.request_checkpoint("test").result()
    smaller = OnlineConfig(replay_size=500, learning_starts=40)
    fresh, _ = start(model, world, seed=0, online=smaller)
    assert not fresh.restore(runtime.store.load_latest(), exact=False)
    assert "replay" in fresh.status["failed"] and fresh.core.counters["transitions"] == 0
    assert all(a is not None for a, _ in run(fresh, world, 3))


def test_measure_learning_step_reports_both_arms():
    figures = measure_learning_step(steps=200, rate_hz=200.0, hidden=(32, 16), block=50)
    assert figures["updates"] > 0 and figures["steps"] == 200
    assert figures["learning"]["p99_us"] > 0 and figures["not_learning"]["p99_us"] > 0 and figures["p99_ratio"] > 0


def test_the_runtime_imports_no_torch_pybullet_or_rclpy():
    code = ("import sys, controller.learning.runtime; "
            "print([m for m in ('torch', 'pybullet', 'gymnasium', 'rclpy') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_bad_online_config_names_the_field():
    with pytest.raises(ValueError, match="learning_starts = 10: expected >= batch_size"):
        OnlineConfig(learning_starts=10)
    for fields, message in (({"block": 0}, "SwapConfig.block = 0: expected an integer >= 1"),
                            ({"trial": 3010}, r"SwapConfig.trial = 3010: expected a multiple of 2 x block \(20\)"),
                            ({"trial": 20}, r"SwapConfig.trial = 20: .* at least two pairs of turns \(40\)"),
                            ({"early_after": 4000}, r"SwapConfig.early_after = 4000: expected <= trial \(3000\)"),
                            ({"margin": 0.0}, "SwapConfig.margin = 0.0: expected a finite number > 0"),
                            ({"keep_z": float("nan")}, "SwapConfig.keep_z = nan: expected a finite number > 0"),
                            ({"early_z": True}, "SwapConfig.early_z = True: expected a finite number > 0")):
        with pytest.raises(ValueError, match=message):
            SwapConfig(**fields)
    runtime_config = ControllerConfig(learning=True)
    assert runtime_config.learning
