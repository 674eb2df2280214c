"""Writing the model file: the Q-network as an ONNX graph (Gemm + Relu, torch.nn.Linear's weight
layout), its weights read back, the model id and probe, the metadata that a contract accepts,
and an atomic save. What a model must satisfy is checked in controller/policy/contract.py.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from controller.actions import ACTION_NAMES
from controller.policy.contract import (
    FORMAT_VERSION,
    IN_MEMORY,
    INPUT_NAME,
    IR_VERSION,
    OPSET,
    OUTPUT_NAME,
    ExpectedContract,
    ModelMetadata,
    Weights,
    _check_size,
    _refuse,
    config_hash,
)
from controller.policy.place_input import encode_place_input


def build_q_network(weights: Weights, metadata: ModelMetadata | None) -> onnx.ModelProto:
    """Gemm(+Relu) per layer, W stored [out, in] with transB=1: torch.nn.Linear's layout,
    so torch and numpy learners exchange weights without a transpose."""
    shapes = [(np.shape(w), np.shape(b)) for w, b in weights]
    if not shapes or any(len(ws) != 2 or bs != ws[:1] for ws, bs in shapes) or \
            any(shapes[i][0][1] != shapes[i - 1][0][0] for i in range(1, len(shapes))):
        raise ValueError(f"weights: expected chained (W [out, in], b [out]) layers, found {shapes}")
    if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b in weights):
        raise ValueError("weights: expected finite values, found NaN or Inf")
    nodes, initializers, x = [], [], INPUT_NAME
    for i, (w, b) in enumerate(weights):
        initializers += [numpy_helper.from_array(np.asarray(w, dtype=np.float32), f"fc{i}.weight"),
                         numpy_helper.from_array(np.asarray(b, dtype=np.float32), f"fc{i}.bias")]
        y = OUTPUT_NAME if i == len(weights) - 1 else f"fc{i}"
        nodes.append(helper.make_node("Gemm", [x, f"fc{i}.weight", f"fc{i}.bias"], [y],
                                      name=f"fc{i}", transB=1))
        if y != OUTPUT_NAME:
            x = f"relu{i}"
            nodes.append(helper.make_node("Relu", [y], [x], name=x))
    io = [helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", n])
          for name, n in ((INPUT_NAME, shapes[0][0][1]), (OUTPUT_NAME, shapes[-1][0][0]))]
    graph = helper.make_graph(nodes, "mmqn_q_network", io[:1], io[1:], initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mmqn", ir_version=IR_VERSION)
    if metadata is not None:
        helper.set_model_props(model, metadata.to_props())
    return model


def read_weights(model: onnx.ModelProto,
                 source: str = IN_MEMORY) -> list[tuple[np.ndarray, np.ndarray]]:
    """The fc{i}.weight/bias initializers as writable float32 copies, for a numpy learner."""
    tensors = {t.name: np.array(numpy_helper.to_array(t), dtype=np.float32)
               for t in model.graph.initializer}
    count = next(i for i in range(len(tensors) + 1) if f"fc{i}.weight" not in tensors)
    if count == 0 or any(f"fc{i}.bias" not in tensors for i in range(count)):
        raise _refuse(source, "initializers", "fc{i}.weight and fc{i}.bias from fc0 on",
                      sorted(tensors))
    return [(tensors[f"fc{i}.weight"], tensors[f"fc{i}.bias"]) for i in range(count)]


def model_id_for(weights: Weights) -> str:
    """sha256 over each layer's shape and little-endian float32 bytes, in order."""
    digest = hashlib.sha256()
    for array in (a for layer in weights for a in layer):
        a = np.ascontiguousarray(array, dtype="<f4")
        digest.update(repr(a.shape).encode() + a.tobytes())
    return "mmqn-" + digest.hexdigest()[:12]


def compute_probe(weights: Weights, rng: np.random.Generator, rows: int = 8,
                  high: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Inputs uniform in [0, high) and their CPU-provider Q-values: the reference for the rest."""
    probe_input = rng.uniform(0.0, high, size=(rows, np.shape(weights[0][0])[1])).astype(np.float32)
    session = ort.InferenceSession(build_q_network(weights, None).SerializeToString(),
                                   providers=["CPUExecutionProvider"])
    return probe_input, session.run([OUTPUT_NAME], {INPUT_NAME: probe_input})[0]


def build_metadata(weights: Weights, contract: ExpectedContract, *, training_config: str,
                   action_velocities: Sequence[tuple[float, float]], rng: np.random.Generator,
                   action_names: tuple[str, ...] = ACTION_NAMES,
                   ir_bearings_deg: tuple[float, ...] = (30.0, 0.0, -30.0),
                   observation_scale: float | None = None) -> ModelMetadata:
    """The metadata that `contract` accepts. Speeds are the caller's (the paper gives
    none); hash, model id and probe are derived here so they cannot disagree. The probe's
    place cells are drawn from [0, high) too: a crop's values lie in [0, 1)."""
    scale = 1.0 / contract.depth_range[1] if observation_scale is None else observation_scale
    probe_input, probe_output = compute_probe(weights, rng, high=contract.depth_range[1] * scale)
    layout = {f.name: getattr(contract, f.name) for f in fields(contract)
              if f.name not in ("n_actions", "place_input")}
    return ModelMetadata(
        format_version=FORMAT_VERSION, place_input=encode_place_input(contract.place_input),
        ir_bearings_deg=tuple(ir_bearings_deg),
        action_names=tuple(action_names), action_velocities=tuple(action_velocities),
        observation_scale=scale, training_config=training_config,
        training_config_hash=config_hash(training_config), model_id=model_id_for(weights),
        probe_input=probe_input, probe_output=probe_output, **layout)


def save_model(model: onnx.ModelProto, path: str | os.PathLike[str]) -> None:
    """Atomic: a reader sees the old file or the new one, never half of one."""
    target = Path(path)
    if target.is_dir():
        raise _refuse(str(target), "model path", "a file path", "a directory")
    if not target.parent.is_dir():
        raise _refuse(str(target), "parent directory", "an existing directory", "none")
    data = model.SerializeToString()
    _check_size(len(data), str(target))
    fd, temp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), 0o644)  # mkstemp's 0600 would hide a shipped model from other users
            os.fsync(f.fileno())
        os.replace(temp, target)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)   # the rename itself must survive a power cut
    finally:
        os.close(dir_fd)
