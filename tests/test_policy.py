"""QPolicy against a numpy forward pass, provider choice and fallback, the probe, and ε-greedy."""

from __future__ import annotations

import itertools
import json
import logging

import numpy as np
import onnx
import onnxruntime
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.errors import UserInputError
from controller.policy.contract import ExpectedContract, ModelError
from controller.policy.model_file import build_metadata, build_q_network, save_model
from controller.policy.onnx_policy import (
    DEFAULT_PROVIDERS,
    DEPLOY_EPSILON,
    PROBE_TOLERANCE,
    EpsilonSchedule,
    PolicyConfig,
    QPolicy,
    commit_turn,
    epsilon_greedy,
)
from controller.policy.place_input import PlaceInput
from tests.model_helpers import (
    PAPER,
    TRAINING_CONFIG,
    VELOCITIES,
    make_model,
    numpy_forward,
    with_props,
)

CPU = "CPUExecutionProvider"
CONTRACT = ExpectedContract()


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    model, metadata, weights = make_model(hidden=PAPER, seed=1)
    path = tmp_path_factory.mktemp("models") / "paper.onnx"
    save_model(model, path)
    return path, metadata, weights


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    model, metadata, weights = make_model(ExpectedContract(memory_frames=0))
    path = tmp_path_factory.mktemp("models") / "tiny.onnx"
    save_model(model, path)
    return path, metadata, weights


def states(width: int, batch: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 1.0, (batch, width)).astype(np.float32)


# --- the control step's path, with and without a place input ------------------------------

def test_the_step_path_appends_the_place_input_unscaled_after_the_scaled_stack(tmp_path):
    contract = ExpectedContract(place_input=PlaceInput(cells=5))
    model, metadata, weights = make_model(contract)
    save_model(model, tmp_path / "placed.onnx")
    policy = QPolicy.load(tmp_path / "placed.onnx", contract)
    assert (policy.width, policy.place_width) == (425, 25)
    stack, place = states(400, 1, 3)[0] * 5.0, states(25, 1, 4)[0]   # metres; a crop in [0, 1)
    scale = np.float32(0.2)
    fed = np.concatenate([stack * scale, place])
    got = policy.scaled_q_values(stack, scale, place)
    np.testing.assert_allclose(got, numpy_forward(weights, fed[None])[0], rtol=1e-5, atol=1e-6)
    assert np.array_equal(got, policy.q_values(fed))
    for bad_stack, bad_place in ((stack[:-1], place), (stack, place[:-1]), (fed, place)):
        with pytest.raises(ValueError, match="expected \\[400\\] and \\[25\\]"):
            policy.scaled_q_values(bad_stack, scale, bad_place)


def test_a_frames_only_model_refuses_a_place_input(tiny_file):
    path, _, _ = tiny_file
    policy = QPolicy.load(path, ExpectedContract(memory_frames=0))
    x = states(80, 1)[0]
    assert policy.place_width == 0
    assert np.array_equal(policy.scaled_q_values(x, np.float32(1.0)), policy.q_values(x))
    with pytest.raises(ValueError, match="place shapes"):
        policy.scaled_q_values(x[:-1], np.float32(1.0), np.zeros(1, np.float32))


# --- q_values -------------------------------------------------------------------------

def test_paper_model_round_trip_matches_numpy(paper):
    path, metadata, weights = paper
    policy = QPolicy.load(path, CONTRACT)
    assert (policy.provider, policy.width, policy.model_id) == (CPU, 400, metadata.model_id)
    assert policy.metadata == metadata
    x = states(400, 64)
    np.testing.assert_allclose(policy.q_values(x), numpy_forward(weights, x), atol=1e-5)
    one = policy.q_values(x[3])
    assert one.shape == (3,) and one.dtype == np.float32
    np.testing.assert_allclose(one, numpy_forward(weights, x[3]), atol=1e-5)


def test_tiny_model_for_memory_size_0(tiny_file):
    path, _, weights = tiny_file
    policy = QPolicy.load(path, ExpectedContract(memory_frames=0))
    x = states(80, 5)
    assert policy.width == 80
    np.testing.assert_allclose(policy.q_values(x), numpy_forward(weights, x), atol=1e-5)


def test_q_values_accepts_float64_and_strided_states(tiny_file):
    path, _, weights = tiny_file
    policy = QPolicy.load(path, ExpectedContract(memory_frames=0))
    wide = states(160, 4).astype(np.float64)
    strided = wide[:, ::2]                       # not C-contiguous, not float32
    np.testing.assert_allclose(policy.q_values(strided), numpy_forward(weights, strided), atol=1e-5)


@pytest.mark.parametrize("shape", [(399,), (2, 401), (2, 2, 400)])
def test_q_values_refuses_the_wrong_width(paper, shape):
    policy = QPolicy.load(paper[0], CONTRACT)
    with pytest.raises(ValueError, match=r"expected \[400\] or \[batch, 400\]") as caught:
        policy.q_values(np.zeros(shape, dtype=np.float32))
    assert str(list(shape)) in str(caught.value)


@settings(max_examples=25, deadline=None)
@given(batch=st.integers(1, 40), seed=st.integers(0, 2**31 - 1))
def test_any_batch_matches_numpy(tiny_file, batch, seed):
    path, _, weights = tiny_file
    policy = QPolicy.load(path, ExpectedContract(memory_frames=0))
    x = states(80, batch, seed) * 1.2    # a little past the scaled range too
    np.testing.assert_allclose(policy.q_values(x), numpy_forward(weights, x), atol=1e-5)


# --- providers ------------------------------------------------------------------------

def test_logs_the_provider_that_runs(paper, caplog):
    caplog.set_level(logging.INFO, logger="controller.policy.onnx_policy")
    QPolicy.load(paper[0], CONTRACT)
    assert any(r.levelno == logging.INFO and f"runs on {CPU}" in r.getMessage()
               and str(paper[0]) in r.getMessage() for r in caplog.records)


def test_default_preference_is_tensorrt_cuda_cpu():
    assert DEFAULT_PROVIDERS == ("TensorrtExecutionProvider", "CUDAExecutionProvider", CPU)
    assert PolicyConfig().providers == DEFAULT_PROVIDERS


def test_a_bogus_provider_first_is_skipped(tiny_file, caplog):
    caplog.set_level(logging.INFO, logger="controller.policy.onnx_policy")
    config = PolicyConfig(providers=("BogusExecutionProvider", CPU))
    policy = QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0), config)
    assert policy.provider == CPU
    assert any("BogusExecutionProvider" in r.getMessage() for r in caplog.records)


def test_cpu_is_the_last_resort_even_when_not_listed(tiny_file):
    config = PolicyConfig(providers=("BogusExecutionProvider",))
    assert QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0), config).provider == CPU


def test_falls_back_to_cpu_when_a_provider_fails_to_start(tiny_file, monkeypatch, caplog):
    real = onnxruntime.InferenceSession
    tried = []

    def session(model, options, providers):
        tried.append(providers[0][0])
        if providers[0][0] == "CUDAExecutionProvider":
            raise RuntimeError("CUDA failure 35: driver too old")
        return real(model, options, providers=providers)

    monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: ["CUDAExecutionProvider", CPU])
    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    caplog.set_level(logging.INFO, logger="controller.policy.onnx_policy")
    policy = QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0))
    assert tried == ["CUDAExecutionProvider", CPU] and policy.provider == CPU
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("CUDAExecutionProvider" in w and "driver too old" in w for w in warnings), warnings
    assert any(f"runs on {CPU}" in r.getMessage() for r in caplog.records)


def test_reports_what_onnxruntime_runs_not_what_was_asked(tiny_file, monkeypatch, caplog):
    # A provider listed as available whose library then fails: onnxruntime quietly uses CPU.
    monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: ["CUDAExecutionProvider", CPU])
    caplog.set_level(logging.INFO, logger="controller.policy.onnx_policy")
    with pytest.warns(UserWarning):
        policy = QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0))
    assert policy.provider == CPU
    assert any("asked onnxruntime for CUDAExecutionProvider, it runs CPUExecutionProvider"
               in r.getMessage() for r in caplog.records)


def test_session_options_follow_the_config(tiny_file, monkeypatch):
    real, seen = onnxruntime.InferenceSession, []

    def session(model, options, providers):
        seen.append(options)
        return real(model, options, providers=providers)

    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0), PolicyConfig(threads=2))
    (options,) = seen
    assert (options.intra_op_num_threads, options.inter_op_num_threads) == (2, 1)
    assert options.execution_mode == onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    assert options.graph_optimization_level == onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL


@pytest.mark.parametrize("threads", [0, -1, True, 1.5])
def test_threads_below_1_are_refused(threads):
    with pytest.raises(UserInputError, match="threads: expected an integer >= 1"):
        PolicyConfig(threads=threads)


def test_empty_provider_list_is_refused():
    with pytest.raises(UserInputError, match="providers"):
        PolicyConfig(providers=())


# --- the probe ------------------------------------------------------------------------

def test_refuses_a_model_whose_probe_output_was_tampered(tmp_path, paper):
    model = onnx.load(paper[0])
    probe = np.array(paper[1].probe_output)
    probe[2, 1] += 3e-4
    path = tmp_path / "tampered.onnx"
    save_model(with_props(model, probe_output=json.dumps(probe.tolist())), path)
    with pytest.raises(ModelError) as caught:
        QPolicy.load(path, CONTRACT)
    message = str(caught.value)
    assert str(path) in message and f"probe on {CPU}" in message
    assert f"<= {PROBE_TOLERANCE:g}" in message and "found 0.0003" in message


def test_refuses_a_provider_that_computes_different_numbers(tiny_file, monkeypatch):
    real = onnxruntime.InferenceSession

    class Drifting:   # stands in for a GPU provider with reduced-precision products
        def __init__(self, model, options, providers):
            self._session = real(model, options, providers=providers)
            self.get_providers = self._session.get_providers
            self.disable_fallback = self._session.disable_fallback
            self.io_binding = self._session.io_binding
            self.run_with_iobinding = self._session.run_with_iobinding

        def run(self, outputs, feed):
            return [self._session.run(outputs, feed)[0] + np.float32(2e-3)]

    monkeypatch.setattr(onnxruntime, "InferenceSession", Drifting)
    with pytest.raises(ModelError, match=r"tiny.onnx: probe on CPUExecutionProvider: .* found 0\.002"):
        QPolicy.load(tiny_file[0], ExpectedContract(memory_frames=0))


def test_load_runs_the_file_checks_first(tmp_path):
    with pytest.raises(ModelError, match="nothing at that path"):
        QPolicy.load(tmp_path / "absent.onnx", CONTRACT)


# --- from_model: online learning swaps weights in -------------------------------------

def test_from_model_serves_new_weights(paper):
    _, _, weights = paper
    new = [(w * np.float32(0.5), b) for w, b in weights]
    metadata = build_metadata(new, CONTRACT, training_config=TRAINING_CONFIG,
                              action_velocities=VELOCITIES, rng=np.random.default_rng(9))
    policy = QPolicy.from_model(build_q_network(new, metadata), metadata, CONTRACT)
    x = states(400, 3)
    np.testing.assert_allclose(policy.q_values(x), numpy_forward(new, x), atol=1e-5)
    assert policy.model_id == metadata.model_id != paper[1].model_id


def test_from_model_refuses_metadata_that_is_not_the_models(paper):
    model = onnx.load(paper[0])
    other = make_model(hidden=(8, 8), seed=5)[1]
    with pytest.raises(ModelError, match="learner: metadata: expected the model's metadata_props"):
        QPolicy.from_model(model, other, CONTRACT, source="learner")


def test_from_model_applies_the_contract(paper):
    model = onnx.load(paper[0])
    with pytest.raises(ModelError, match=r"<in-memory model>: metadata control_period_s: "
                                         r"expected 0.1 \(controller config\), found 0.2 \(model\)"):
        QPolicy.from_model(model, paper[1], ExpectedContract(control_period_s=0.1))


# --- ε ----------------------------------------------------------------------------------

@pytest.mark.parametrize("step, epsilon", [(0, 1.0), (2500, 0.55), (5000, 0.1), (10000, 0.1)])
def test_epsilon_schedule_is_the_papers(step, epsilon):
    assert EpsilonSchedule().value(step) == pytest.approx(epsilon, abs=1e-12)


def test_epsilon_schedule_is_monotone_and_validated():
    values = [EpsilonSchedule().value(s) for s in range(0, 6000, 7)]
    assert all(a >= b for a, b in itertools.pairwise(values))
    assert EpsilonSchedule(anneal_steps=0).value(0) == 0.1
    with pytest.raises(ValueError):
        EpsilonSchedule().value(-1)
    with pytest.raises(UserInputError):
        EpsilonSchedule(end=1.5)
    assert DEPLOY_EPSILON == 0.0


def test_greedy_is_argmax_with_ties_to_the_lowest_index():
    rng = np.random.default_rng(0)
    for _ in range(500):
        q = rng.normal(size=3).astype(np.float32)
        assert epsilon_greedy(q, 0.0, rng) == int(np.argmax(q))
    assert epsilon_greedy(np.array([1.0, 2.0, 2.0]), 0.0, rng) == 1
    assert epsilon_greedy(np.zeros(3), 0.0, rng) == 0


def test_epsilon_1_is_uniform():
    rng, q = np.random.default_rng(1), np.array([0.0, 0.0, 9.0])
    counts = np.bincount([epsilon_greedy(q, 1.0, rng) for _ in range(30000)], minlength=3)
    np.testing.assert_allclose(counts / counts.sum(), [1 / 3] * 3, atol=0.015)


def test_epsilon_explores_at_its_rate():
    rng, q = np.random.default_rng(2), np.array([0.0, 0.0, 1.0])
    actions = np.array([epsilon_greedy(q, 0.3, rng) for _ in range(30000)])
    # Exploring picks forward a third of the time too: non-forward share is 0.3 * 2/3.
    assert np.mean(actions != 2) == pytest.approx(0.2, abs=0.01)


def test_same_seed_same_actions_and_a_fixed_draw_pattern():
    q = np.random.default_rng(3).normal(size=(200, 3))
    def run(seed):
        return [epsilon_greedy(row, 0.5, np.random.default_rng(seed)) for row in q]
    assert run(7) == run(7)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    epsilon_greedy(q[0], 0.0, a)     # exploitation still consumes exactly one random()
    b.random()
    assert a.random() == b.random()
    a, b = np.random.default_rng(12), np.random.default_rng(12)
    epsilon_greedy(q[0], 1.0, a)     # exploration: one random(), then one integers(3)
    b.random()
    b.integers(3)
    assert a.random() == b.random()


@pytest.mark.parametrize("epsilon", [-0.1, 1.1, float("nan")])
def test_epsilon_outside_0_1_is_refused(epsilon):
    with pytest.raises(ValueError, match="epsilon"):
        epsilon_greedy(np.zeros(3), epsilon, np.random.default_rng(0))


# --- parity with torch (the training side) ---------------------------------------------

@pytest.mark.slow
def test_parity_with_torch_sequential(paper):
    torch = pytest.importorskip("torch")
    path, _, weights = paper
    net = torch.nn.Sequential(torch.nn.Linear(400, 512), torch.nn.ReLU(), torch.nn.Linear(512, 256),
                              torch.nn.ReLU(), torch.nn.Linear(256, 3))
    with torch.no_grad():
        for layer, (w, b) in zip([net[0], net[2], net[4]], weights, strict=False):
            layer.weight.copy_(torch.from_numpy(w))
            layer.bias.copy_(torch.from_numpy(b))
        x = states(400, 256, seed=4)
        expected = net(torch.from_numpy(x)).numpy()
    policy = QPolicy.load(path, CONTRACT)
    assert np.max(np.abs(policy.q_values(x) - expected)) <= 1e-5
    for row in range(0, 256, 37):
        assert np.max(np.abs(policy.q_values(x[row]) - expected[row])) <= 1e-5


# --- the turn commitment ------------------------------------------------------------------

@pytest.mark.parametrize("chosen, previous, driven", [
    (0, None, 0), (1, None, 1), (2, None, 2),   # nothing in progress: the choice stands
    (1, 0, 0), (0, 1, 1),                       # a reversal keeps the turn in progress
    (0, 0, 0), (2, 0, 2), (2, 1, 2),            # forward always ends it
    (1, 2, 1), (0, 2, 0),                       # a new turn after forward takes its own direction
])
def test_commit_turn(chosen, previous, driven):
    assert commit_turn(chosen, previous) == driven
