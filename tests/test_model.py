"""The model file contract: building, metadata round trip, saving. Every refusal of
check_model_file: tests/test_model_refusals.py."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from controller.errors import UserInputError
from controller.policy.contract import (
    ExpectedContract,
    ModelError,
    ModelMetadata,
    check_model_file,
    config_hash,
    input_width,
)
from controller.policy.model_file import build_q_network, compute_probe, model_id_for, read_weights, save_model
from tests.model_helpers import (
    TRAINING_CONFIG,
    VELOCITIES,
    numpy_forward,
    seeded_weights,
    write,
)

# --- building and reading -------------------------------------------------------------

@pytest.mark.parametrize("frames, width", [(0, 80), (3, 240), (5, 400), (8, 640), (16, 1280)])
def test_input_width_is_80_per_frame_and_one_frame_for_size_0(frames, width):
    assert input_width(frames) == width
    assert ExpectedContract(memory_frames=frames).width == width


def test_input_width_refuses_negative_frames():
    with pytest.raises(UserInputError, match="memory_frames -1"):
        input_width(-1)


def test_graph_layout_is_gemm_relu_with_torch_linear_weights(tiny):
    model = tiny[0]
    assert [op.version for op in model.opset_import if op.domain in ("", "ai.onnx")] == [17]
    assert [n.op_type for n in model.graph.node] == ["Gemm", "Relu", "Gemm", "Relu", "Gemm"]
    assert all(a.i == 1 for n in model.graph.node if n.op_type == "Gemm"
               for a in n.attribute if a.name == "transB")
    assert sorted(t.name for t in model.graph.initializer) == sorted(
        f"fc{i}.{p}" for i in range(3) for p in ("weight", "bias"))
    (state,), (q,) = model.graph.input, model.graph.output
    assert (state.name, q.name) == ("state", "q_values")
    assert state.type.tensor_type.shape.dim[0].dim_param == "batch"
    assert state.type.tensor_type.shape.dim[1].dim_value == 400
    assert q.type.tensor_type.shape.dim[1].dim_value == 3
    onnx.checker.check_model(model)


def test_graph_runs_any_batch_and_matches_numpy(tiny):
    model, _, weights = tiny
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    for batch in (1, 7, 32):
        x = np.random.default_rng(batch).uniform(0, 1, (batch, 400)).astype(np.float32)
        got = session.run(["q_values"], {"state": x})[0]
        np.testing.assert_allclose(got, numpy_forward(weights, x), atol=1e-5)


def test_read_weights_returns_what_was_built(tiny):
    model, _, weights = tiny
    back = read_weights(model)
    assert len(back) == len(weights)
    for (w, b), (w2, b2) in zip(weights, back, strict=False):
        np.testing.assert_array_equal(w, w2)
        np.testing.assert_array_equal(b, b2)
        assert w2.dtype == np.float32 and w2.flags.writeable


def test_build_refuses_unchained_or_non_finite_weights():
    weights = seeded_weights(80)
    with pytest.raises(ValueError, match="chained"):
        build_q_network([weights[0], weights[2]], None)
    bad = [(w.copy(), b.copy()) for w, b in weights]
    bad[1][0][0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        build_q_network(bad, None)


def test_model_id_follows_the_weights():
    a, b = seeded_weights(80, seed=1), seeded_weights(80, seed=2)
    assert model_id_for(a) == model_id_for(seeded_weights(80, seed=1))
    assert model_id_for(a) != model_id_for(b)
    assert model_id_for(a).startswith("mmqn-") and len(model_id_for(a)) == 5 + 12


def test_probe_is_seeded_and_matches_numpy():
    weights = seeded_weights(240)
    x1, y1 = compute_probe(weights, np.random.default_rng(3))
    x2, _ = compute_probe(weights, np.random.default_rng(3))
    assert x1.shape == (8, 240) and y1.shape == (8, 3) and x1.dtype == y1.dtype == np.float32
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_allclose(y1, numpy_forward(weights, x1), atol=1e-5)


# --- metadata -------------------------------------------------------------------------

def test_metadata_round_trips_through_props(tiny):
    _, metadata, _ = tiny
    props = metadata.to_props()
    assert all(k.startswith("mmqn.") and isinstance(v, str) for k, v in props.items())
    assert json.loads(props["mmqn.band_rows"]) == [40, 60]
    assert props["mmqn.training_config"] == TRAINING_CONFIG
    back = ModelMetadata.from_props(props, "x.onnx")
    assert back == metadata
    np.testing.assert_array_equal(back.probe_input, metadata.probe_input)   # exact, not close
    np.testing.assert_array_equal(back.probe_output, metadata.probe_output)
    assert back.band_rows == (40, 60) and back.ir_sections == ((0, 20), (20, 60), (60, 80))
    assert back.action_velocities == VELOCITIES and back.ir_bearings_deg == (30.0, 0.0, -30.0)
    assert back.training_config_hash == config_hash(TRAINING_CONFIG)
    assert back.observation_scale == pytest.approx(1 / 5.0)


def test_metadata_survives_save_and_check(tmp_path, tiny):
    model, metadata, weights = tiny
    loaded, back = check_model_file(write(model, tmp_path / "m.onnx"), ExpectedContract())
    assert back == metadata and back.model_id == model_id_for(weights)
    assert read_weights(loaded)[0][0].tobytes() == weights[0][0].tobytes()


def test_metadata_is_frozen_with_read_only_arrays(tiny):
    _, metadata, _ = tiny
    with pytest.raises(AttributeError):
        metadata.memory_frames = 3  # type: ignore[misc]  # assigning to a frozen field is the test
    with pytest.raises(ValueError):
        metadata.probe_input[0, 0] = 1.0


def test_metadata_equality_sees_the_probe(tiny):
    _, metadata, _ = tiny
    probe = np.array(metadata.probe_output)
    probe[0, 0] += 1e-3
    assert replace(metadata, probe_output=probe) != metadata


@pytest.mark.parametrize("key", ["memory_frames", "probe_input", "training_config"])
def test_from_props_names_a_missing_key(tiny, key):
    props = tiny[1].to_props()
    del props[f"mmqn.{key}"]
    with pytest.raises(ModelError, match=f"x.onnx: metadata mmqn.{key}: expected a value"):
        ModelMetadata.from_props(props, "x.onnx")


@pytest.mark.parametrize("key, value", [
    ("memory_frames", "five"), ("memory_frames", "5.0"), ("band_rows", "[40]"),
    ("depth_range", '["a", 5]'), ("ir_threshold", "NaN"), ("action_names", "[1, 2, 3]"),
    ("probe_input", "[1, 2]"), ("ir_sections", "{"),
])
def test_from_props_names_a_garbled_key(tiny, key, value):
    props = {**tiny[1].to_props(), f"mmqn.{key}": value}
    with pytest.raises(ModelError, match=f"x.onnx: metadata mmqn.{key}: expected a valid value"):
        ModelMetadata.from_props(props, "x.onnx")


def test_from_props_refuses_inconsistent_lengths(tiny):
    props = {**tiny[1].to_props(), "mmqn.action_velocities": "[[0.0, 1.0], [0.3, 0.0]]"}
    with pytest.raises(ModelError, match=r"action_velocities: expected 3 \(one per action name\), found 2"):
        ModelMetadata.from_props(props, "x.onnx")


# --- saving ---------------------------------------------------------------------------

def test_save_is_atomic_and_leaves_no_temporary_file(tmp_path, tiny):
    target = tmp_path / "m.onnx"
    target.write_bytes(b"old")
    save_model(tiny[0], target)
    assert os.listdir(tmp_path) == ["m.onnx"]
    assert target.read_bytes() == tiny[0].SerializeToString()


def test_save_refuses_a_directory(tmp_path, tiny):
    with pytest.raises(ModelError, match=f"{tmp_path}: model path: expected a file path, found a directory"):
        save_model(tiny[0], tmp_path)
    with pytest.raises(ModelError, match="parent directory"):
        save_model(tiny[0], tmp_path / "missing" / "m.onnx")
