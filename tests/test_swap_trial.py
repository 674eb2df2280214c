"""The trial of a swapped-in model (controller/learning/trial.py) on the robot's real reward noise.

tests/data/reward_streams.npz holds ten recorded reward streams of the shipped model (frozen,
ε = 0.1, 8,000 steps each on the held-out maps of `mmqn adapt`), written by
`python -m training.gate_study record tests/data/reward_streams.npz`. A trial replayed on one
of them compares the stream with itself, the candidate's turns paid `loss` less per step: the
issue's "a candidate worse by 0.05 per step". The rest runs the trial through LearningCore.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.learning.learning_core import OnlineConfig
from controller.learning.model_swap import SwapConfig
from controller.learning.trial import CANDIDATE, GOOD, PerformanceWatch, paired, replay_stream
from tests.controller_fixtures import write_model
from tests.test_resume_exact import CONFIG, ToyWorld, run, start

STREAMS = Path(__file__).parent / "data" / "reward_streams.npz"
OFFSETS = (0, 2500, 5000)      # three trials of 3,000 steps in each 8,000-step stream


@pytest.fixture(scope="module")
def streams() -> np.ndarray:
    with np.load(STREAMS) as data:
        return data["rewards"].astype(np.float64) / 10.0     # stored as int8 tenths


def test_the_streams_are_as_noisy_as_the_robots_reward(streams):
    """A 0.05 loss is far inside what two 300-step windows of one model differ by: the old gate's blind spot."""
    assert streams.shape == (10, 8000) and set(np.unique(streams)) == {-2.0, -1.0, -0.1, 0.2}
    diffs = [s[t:t + 300].mean() - s[t - 300:t].mean() for s in streams for t in range(300, 7701, 100)]
    assert 0.3 < streams.std() < 0.4 and np.std(diffs) > 0.1
    old_gate = np.mean([d - 0.05 < -0.15 for d in diffs])    # reward_drop 0.15 on a 0.05 loss
    assert old_gate < 0.2, "the old before/after gate rolls back most 0.05 losses: not the noise measured"


def test_a_candidate_worse_by_0_05_per_step_is_rolled_back(streams):
    cfg = SwapConfig()
    verdicts = [replay_stream(s[t:], 0.05, cfg) for s in streams for t in OFFSETS]
    rolled_back = [v for v in verdicts if v[0] == "rollback"]
    assert len(rolled_back) >= 0.9 * len(verdicts), [why for outcome, _, why in verdicts if outcome == "keep"]
    assert all(steps <= cfg.trial for _, steps, _ in rolled_back)


def test_an_equal_candidate_is_kept(streams):
    cfg = SwapConfig()
    verdicts = [replay_stream(s[t:], 0.0, cfg) for s in streams for t in OFFSETS]
    kept = [v for v in verdicts if v[0] == "keep"]
    assert len(kept) >= 0.8 * len(verdicts), [why for outcome, _, why in verdicts if outcome == "rollback"]
    assert all(steps == cfg.trial for _, steps, _ in kept), "kept only at the trial's end"


def test_a_much_worse_candidate_is_rolled_back_at_the_first_look(streams):
    cfg = SwapConfig()
    verdicts = [replay_stream(s[t:], 0.3, cfg) for s in streams for t in OFFSETS]
    assert all(outcome == "rollback" and "clearly worse" in why and steps == cfg.early_after
               for outcome, steps, why in verdicts), verdicts


def test_paired_difference_and_its_error():
    sums = np.array([[1.0, 2.0], [3.0, 3.0], [0.0, 0.0]])
    counts = np.array([[10, 10], [10, 10], [10, 0]])          # the last pair is not complete: left out
    p = paired(sums, counts)
    assert p.pairs == 2 and p.difference == pytest.approx(0.05) and p.error == pytest.approx(0.05)
    assert paired(sums[:1], counts[:1]).error == np.inf


def test_a_late_transition_counts_in_its_models_last_turn():
    """Asynchronous mode: a transition of the model whose turn just ended arrives after the switch."""
    watch = PerformanceWatch(SwapConfig(block=2, trial=8, early_after=8))
    watch.swapped()
    assert not watch.record(1.0, False, False, CANDIDATE) and watch.record(1.0, False, False, CANDIDATE)
    assert watch.driving == GOOD
    assert not watch.record(5.0, True, False, CANDIDATE)     # late: the candidate's turn 0, no turn ended
    assert not watch.record(0.0, False, False, None)         # another model's: not counted
    assert watch.counts.tolist() == [[0, 3], [0, 0]] and watch.sums[0, CANDIDATE] == 7.0 and watch.in_turn == 0
    assert watch.vetoes.tolist() == [0, 1]


def test_the_washout_leaves_the_start_of_each_turn_unscored():
    watch = PerformanceWatch(SwapConfig(block=4, washout=2, trial=16, early_after=16))
    watch.swapped()
    for k in range(8):                                       # one pair: the candidate's turn, then the good model's
        watch.record(float(k), k == 0, k == 5, watch.driving)
    assert watch.counts.tolist()[0] == [2, 2] and watch.sums.tolist()[0] == [6.0 + 7.0, 2.0 + 3.0]
    assert watch.vetoes.tolist() == [0, 1] and watch.contacts.tolist() == [1, 0], "vetoes and contacts all count"
    with pytest.raises(ValueError, match=r"SwapConfig.washout = 4: expected < block \(4\)"):
        SwapConfig(block=4, washout=4, trial=16)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("m") / "small.onnx", CONFIG, hidden=(32, 16), seed=3)


TRIAL = OnlineConfig(learning_starts=40, swap_every=60, target_update_every=50,
                     swap=SwapConfig(shadow_size=32, block=5, trial=100, early_after=40))


def swapped_core(model):
    runtime, controller = start(model, ToyWorld(0), seed=0, online=TRIAL)
    run(runtime, ToyWorld(4), 60)
    core = runtime.core
    for (w, _b) in core.learner.online:
        w *= 1.01
    core._try_swap()
    assert core.watch.on_trial and core.candidate is not None
    return runtime, controller, core


def test_transitions_are_credited_to_the_model_that_drove(model):
    _, _, core = swapped_core(model)
    assert core.arm_of(core.candidate.model_id) == CANDIDATE and core.arm_of(core.good.model_id) == GOOD
    assert core.arm_of("mmqn-000000000000") is None and core.arm_of(None) == core.watch.driving


def test_an_equal_candidate_replaces_the_good_model_at_the_trials_end(model):
    _, controller, core = swapped_core(model)
    candidate = core.candidate
    rng = np.random.default_rng(2)
    while core.watch.on_trial:
        core.observe(0.1 + rng.normal(0, 0.01), False, False, core.arm_of(controller.policy.model_id))
    assert core.good is candidate and core.candidate is None and controller.policy is candidate
    assert core.counters["rollbacks"] == 0 and "kept" in core.reason


def test_a_trial_resumes_from_the_checkpoint_state_and_restarts_under_other_settings(model):
    _, _, core = swapped_core(model)
    for _ in range(7):
        core.observe(0.2, False, False, core.watch.driving)
    groups, meta = core.get_state()
    assert meta["candidate_at"] == core.candidate_at and meta["watch"]["turn"] == 1
    runtime, _ = start(model, ToyWorld(0), seed=5, online=TRIAL)
    runtime.core.set_state(groups, meta, exact=True)
    again = runtime.core
    assert again.candidate.model_id == core.candidate.model_id and again.deployed is again.good
    assert (again.watch.turn, again.watch.in_turn) == (1, 2)
    assert again.watch.counts.tolist() == core.watch.counts.tolist()
    other = OnlineConfig(learning_starts=40, swap_every=60, target_update_every=50,
                         swap=SwapConfig(shadow_size=32, block=10, trial=100, early_after=40))
    restarted, _ = start(model, ToyWorld(0), seed=5, online=other)
    restarted.core.set_state(groups, meta, exact=True)
    assert restarted.core.watch.on_trial and restarted.core.watch.turn == 0 and restarted.core.watch.counts.sum() == 0
    assert restarted.core.deployed is restarted.core.candidate, "a restarted trial starts with the candidate's turn"
