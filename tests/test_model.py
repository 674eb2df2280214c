"""The model file contract: building, metadata round trip, and every refusal of check_model_file."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from bench.random_model import random_model, random_weights
from controller.errors import UserInputError
from controller.policy.contract import (
    FORMAT_VERSION,
    MAX_MODEL_BYTES,
    MAX_NODES,
    ExpectedContract,
    ModelError,
    ModelMetadata,
    check_model,
    check_model_file,
    config_hash,
    input_width,
)
from controller.policy.model_file import build_q_network, compute_probe, model_id_for, read_weights, save_model

TRAINING_CONFIG = json.dumps({"gamma": 0.99, "lr": 1e-4, "memory_frames": 5}, sort_keys=True)
VELOCITIES = ((0.0, 0.8), (0.0, -0.8), (0.3, 0.0))
TINY = (16, 8)          # 80·n -> 16 -> 8 -> 3: fast enough for every refusal
PAPER = (512, 256)      # 400 -> 512 -> 256 -> 3
PAPER_CONTRACT = ExpectedContract()   # 5 frames, 5 Hz


def seeded_weights(width: int, hidden: tuple[int, ...] = TINY, seed: int = 0):
    return random_weights(width, hidden, seed, bias_scale=0.05)   # non-zero biases: the export must carry them


def numpy_forward(weights, x: np.ndarray) -> np.ndarray:
    h = np.asarray(x, dtype=np.float32)
    for i, (w, b) in enumerate(weights):
        h = h @ w.T + b
        if i < len(weights) - 1:
            h = np.maximum(h, 0.0)
    return h


def make_model(contract: ExpectedContract = PAPER_CONTRACT, hidden=TINY, seed: int = 0):
    return random_model(contract, VELOCITIES, hidden, seed, bias_scale=0.05, training_config=TRAINING_CONFIG)


def write(model: onnx.ModelProto, path: Path) -> Path:
    save_model(model, path)
    return path


def with_props(model: onnx.ModelProto, **changes: str) -> onnx.ModelProto:
    """A copy whose mmqn.<key> metadata_props are replaced (value None removes the key)."""
    props = {p.key: p.value for p in model.metadata_props}
    for key, value in changes.items():
        if value is None:
            props.pop(f"mmqn.{key}")
        else:
            props[f"mmqn.{key}"] = value
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    del copy.metadata_props[:]
    helper.set_model_props(copy, props)
    return copy


def refusal(path: Path, contract: ExpectedContract = PAPER_CONTRACT) -> str:
    with pytest.raises(ModelError) as caught:
        check_model_file(path, contract)
    message = str(caught.value)
    assert str(path) in message, message
    return message


@pytest.fixture(scope="module")
def tiny():
    return make_model()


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


# --- every refusal of check_model_file, in its order ----------------------------------

def test_refuses_a_missing_path(tmp_path):
    assert "expected an existing file, found nothing at that path" in refusal(tmp_path / "none.onnx")


def test_refuses_a_directory(tmp_path):
    (tmp_path / "dir.onnx").mkdir()
    assert "expected a file, found a directory" in refusal(tmp_path / "dir.onnx")


def test_refuses_an_oversized_file_before_reading_it(tmp_path, monkeypatch):
    path = tmp_path / "huge.onnx"
    with open(path, "wb") as f:
        f.truncate(MAX_MODEL_BYTES + 1)   # sparse: no 64 MB written
    monkeypatch.setattr(Path, "read_bytes", lambda self: pytest.fail("read an oversized file"))
    message = refusal(path)
    assert f"expected <= {MAX_MODEL_BYTES} bytes, found {MAX_MODEL_BYTES + 1} bytes" in message


def test_refuses_a_truncated_file(tmp_path, tiny):
    data = tiny[0].SerializeToString()
    path = tmp_path / "cut.onnx"
    path.write_bytes(data[: len(data) // 2])
    assert "expected an ONNX model, found not an ONNX model" in refusal(path)


@pytest.mark.parametrize("content", [b"", b"\x00" * 100, b"not a model at all\n",
                                     np.random.default_rng(0).bytes(4096)])
def test_refuses_bytes_that_are_not_onnx(tmp_path, content):
    path = tmp_path / "junk.onnx"
    path.write_bytes(content)
    assert "not an ONNX model" in refusal(path)


def test_refuses_external_data(tmp_path, tiny):
    path, model = tmp_path / "ext.onnx", onnx.ModelProto()
    model.CopyFrom(tiny[0])   # saving with external data rewrites the proto in place
    onnx.save_model(model, path, save_as_external_data=True, all_tensors_to_one_file=True,
                    location="ext.onnx.data", size_threshold=0)
    assert "external data (data_location EXTERNAL)" in refusal(path)


@pytest.mark.parametrize("domain", ["com.microsoft", "my.custom.ops"])
def test_refuses_non_default_operator_domains(tmp_path, tiny, domain):
    model = onnx.ModelProto()
    model.CopyFrom(tiny[0])
    model.graph.node[1].domain = domain
    model.opset_import.append(helper.make_opsetid(domain, 1))
    message = refusal(write(model, tmp_path / "dom.onnx"))
    assert "domain" in message and repr(domain) in message and "''" in message


def test_refuses_an_oversized_graph(tmp_path, tiny):
    model = onnx.ModelProto()
    model.CopyFrom(tiny[0])
    first = model.graph.node[0]
    first.input[0] = "id0"
    extra = [helper.make_node("Identity", [f"id{i + 1}" if i + 1 < MAX_NODES else "state"],
                              [f"id{i}"]) for i in range(MAX_NODES)]
    nodes = [*reversed(extra), *model.graph.node]   # topological: the one reading "state" first
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    onnx.checker.check_model(model)   # a valid graph, only too big
    message = refusal(write(model, tmp_path / "big.onnx"))
    assert f"expected <= {MAX_NODES} nodes, found {MAX_NODES + 5} nodes" in message


def test_refuses_what_the_onnx_checker_refuses(tmp_path, tiny):
    model = onnx.ModelProto()
    model.CopyFrom(tiny[0])
    model.graph.node[2].input[0] = "nowhere"
    assert "onnx checker: expected a valid model" in refusal(write(model, tmp_path / "bad.onnx"))


def test_refuses_a_model_for_3_frames_under_a_controller_for_5(tmp_path):
    model, _, _ = make_model(ExpectedContract(memory_frames=3))
    message = refusal(write(model, tmp_path / "three.onnx"), ExpectedContract(memory_frames=5))
    assert "5 memory frames) (controller config)" in message
    assert "3 memory frames) (model)" in message


def test_refuses_wrong_input_dtype_and_fixed_batch(tmp_path, tiny):
    model = onnx.ModelProto()
    model.CopyFrom(tiny[0])
    model.graph.input[0].type.tensor_type.elem_type = TensorProto.DOUBLE
    assert "dtype: expected float32, found DOUBLE" in refusal(write(model, tmp_path / "f64.onnx"))
    model.CopyFrom(tiny[0])
    model.graph.input[0].type.tensor_type.shape.dim[0].dim_value = 1
    assert "symbolic batch" in refusal(write(model, tmp_path / "b1.onnx"))


def test_refuses_wrong_names_and_action_count(tmp_path):
    model, _, _ = make_model()
    renamed = onnx.ModelProto()
    renamed.CopyFrom(model)
    renamed.graph.output[0].name = "q"
    renamed.graph.node[-1].output[0] = "q"
    assert "graph outputs: expected ['q_values'], found ['q']" in refusal(
        write(renamed, tmp_path / "names.onnx"))
    message = refusal(write(model, tmp_path / "three.onnx"), ExpectedContract(n_actions=4))
    assert "width: expected 4 (controller config), found 3 (model)" in message


def test_refuses_a_model_without_metadata(tmp_path):
    graph_only = build_q_network(seeded_weights(400), None)
    assert "expected mmqn.* metadata_props, found none" in refusal(
        write(graph_only, tmp_path / "bare.onnx"))


def test_refuses_garbled_metadata_in_a_file(tmp_path, tiny):
    message = refusal(write(with_props(tiny[0], memory_frames=None), tmp_path / "nokey.onnx"))
    assert "mmqn.memory_frames" in message


def test_refuses_a_newer_format(tmp_path, tiny):
    model = with_props(tiny[0], format_version=str(FORMAT_VERSION + 1), memory_frames='"renamed"')
    message = refusal(write(model, tmp_path / "new.onnx"))
    assert f"format_version: expected <= {FORMAT_VERSION} (this controller), " \
           f"found {FORMAT_VERSION + 1} (model): a newer format" in message


def test_refuses_a_training_config_that_does_not_match_its_hash(tmp_path, tiny):
    model = with_props(tiny[0], training_config=TRAINING_CONFIG.replace("0.99", "0.9"))
    message = refusal(write(model, tmp_path / "hash.onnx"))
    assert "training_config_hash" in message and config_hash(TRAINING_CONFIG) in message


@pytest.mark.parametrize("field, ours, theirs", [
    ("band_rows", (30, 60), "(40, 60)"),
    ("depth_range", (0.3, 5.0), "(0.5, 5.0)"),
    ("ir_sections", ((0, 30), (30, 50), (50, 80)), "((0, 20), (20, 60), (60, 80))"),
    ("ir_threshold", 0.4, "0.5"),
    ("control_period_s", 0.1, "0.2"),
])
def test_refuses_each_contract_mismatch_naming_both_values(tmp_path, tiny, field, ours, theirs):
    message = refusal(write(tiny[0], tmp_path / "m.onnx"), replace(ExpectedContract(), **{field: ours}))
    assert f"metadata {field}: expected {ours} (controller config), found {theirs} (model)" in message


def test_contract_floats_compare_within_rounding(tmp_path, tiny):
    contract = ExpectedContract(control_period_s=1 / 5.0, depth_range=[0.5, 5], band_rows=[40, 60])
    check_model_file(write(tiny[0], tmp_path / "m.onnx"), contract)


def test_refuses_a_probe_of_the_wrong_width(tmp_path, tiny):
    model = with_props(tiny[0], probe_input=json.dumps(np.zeros((8, 240)).tolist()))
    assert "probe shapes: expected input [k >= 1, 400] and output [k, 3], found [8, 240]" in refusal(
        write(model, tmp_path / "probe.onnx"))


def test_check_model_in_memory_names_its_source(tiny):
    with pytest.raises(ModelError, match="^learner: metadata memory_frames"):
        check_model(with_props(tiny[0], memory_frames="3"), ExpectedContract(), "learner")


def test_the_paper_network_builds_checks_and_round_trips(tmp_path):
    model, metadata, weights = make_model(hidden=PAPER)
    assert [w.shape for w, _ in weights] == [(512, 400), (256, 512), (3, 256)]
    _, back = check_model_file(write(model, tmp_path / "paper.onnx"), ExpectedContract())
    assert back == metadata
    assert (tmp_path / "paper.onnx").stat().st_size < 2 * 1024 * 1024
