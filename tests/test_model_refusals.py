"""Every refusal of check_model_file, in the order it checks (the model contract: docs/design.md §6)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from controller.policy.contract import (
    FORMAT_VERSION,
    MAX_MODEL_BYTES,
    MAX_NODES,
    ExpectedContract,
    ModelError,
    check_model,
    check_model_file,
    config_hash,
)
from controller.policy.model_file import build_q_network
from tests.model_helpers import (
    PAPER,
    TRAINING_CONFIG,
    make_model,
    refusal,
    seeded_weights,
    with_props,
    write,
)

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
