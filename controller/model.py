"""The model file contract (DESIGN §6): a Q-network in ONNX plus the metadata that ties it
to the perception it was trained on.

A model trained on 5 frames at 5 Hz with the IR override at 0.5 m is a different policy
from the same weights fed 3 frames at 10 Hz, and nothing in the numbers would show it:
the robot would simply drive badly. So the file carries its observation contract, and
the controller refuses a file whose contract differs from its config, naming both
values. Files come from outside (a USB stick, a download), so they are checked before
onnxruntime ever sees them: size before reading, no external data (which would make
onnxruntime open other paths), only default-domain operators, a bounded graph.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from controller.errors import UserInputError

FORMAT_VERSION = 1
MAX_MODEL_BYTES = 64 * 1024 * 1024     # the 400-512-256-3 network is 1.4 MB; 64 MB is a bug or an attack
MAX_NODES = 64
OPSET = 17
# IR 8 is the one that goes with opset 17; onnx's newest IR would be refused by the
# older onnxruntime a Jetson can install (1.23 for cp310, DESIGN §10).
IR_VERSION = 8
INPUT_NAME = "state"
OUTPUT_NAME = "q_values"
PROP_PREFIX = "mmqn."
DEFAULT_DOMAINS = ("", "ai.onnx")
PROBE_ROWS = 8
IN_MEMORY = "<in-memory model>"


class ModelError(UserInputError):
    """A model file or model that does not meet the contract; the message names the file."""


def _refuse(source: str, field: str, expected: object, found: object) -> ModelError:
    return ModelError(f"{source}: {field}: expected {expected}, found {found}")


@dataclass(frozen=True)
class ExpectedContract:
    """What the controller's config requires of a model; built by the caller from its
    config. The defaults are the paper's layout at 5 Hz."""
    memory_frames: int = 5
    columns: int = 80
    band_rows: tuple[int, int] = (40, 60)
    depth_range: tuple[float, float] = (0.5, 5.0)
    ir_sections: tuple[tuple[int, int], ...] = ((0, 20), (20, 60), (60, 80))
    ir_threshold: float = 0.5
    control_period_s: float = 0.2
    n_actions: int = 3

    @property
    def width(self) -> int:
        return input_width(self.memory_frames, self.columns)


def input_width(memory_frames: int, columns: int = 80) -> int:
    """Memory size 0 is the paper's "current vector alone": one frame wide."""
    if memory_frames < 0 or columns < 1:
        raise UserInputError(f"memory_frames {memory_frames}, columns {columns}: expected "
                             "memory_frames >= 0 and columns >= 1")
    return columns * max(memory_frames, 1)


@dataclass(frozen=True, eq=False)
class ModelMetadata:
    format_version: int
    memory_frames: int
    columns: int
    band_rows: tuple[int, int]
    depth_range: tuple[float, float]
    ir_sections: tuple[tuple[int, int], ...]
    ir_bearings_deg: tuple[float, ...]        # REP 103: positive is to the robot's left
    ir_threshold: float
    action_names: tuple[str, ...]
    action_velocities: tuple[tuple[float, float], ...]   # (linear m/s, angular rad/s)
    control_period_s: float                   # the memory stack spans n periods: part of the policy
    observation_scale: float                  # network input = ranges_m * observation_scale
    training_config: str
    training_config_hash: str
    model_id: str
    probe_input: np.ndarray                   # float32 [k, width], already scaled
    probe_output: np.ndarray                  # float32 [k, n_actions]

    def __post_init__(self) -> None:
        # Frozen means frozen: the arrays are private read-only float32 copies.
        for name in ("probe_input", "probe_output"):
            array = np.array(getattr(self, name), dtype=np.float32, order="C", copy=True)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ModelMetadata):
            return NotImplemented
        return self.to_props() == other.to_props()

    __hash__ = None  # type: ignore[assignment]  # it holds arrays

    def to_props(self) -> dict[str, str]:
        return {PROP_PREFIX + f.name: _encode(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_props(cls, props: dict[str, str], source: str) -> "ModelMetadata":
        # format_version first: a newer format may have renamed every other key, and
        # "newer format" is the message that tells the user what to do.
        _check_version(_decode(props, "format_version", source), source)
        metadata = cls(**{f.name: _decode(props, f.name, source) for f in fields(cls)})
        _check_consistency(metadata, source)
        return metadata


# --- metadata codecs: JSON for numbers, tuples and arrays; free text as is -----------

def _int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"not an integer: {v!r}")
    return v


def _float(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"not a finite number: {v!r}")
    return float(v)


def _str(v: Any) -> str:
    if not isinstance(v, str):
        raise ValueError(f"not a string: {v!r}")
    return v


def _tuple(item: Callable[[Any], Any], length: int | None = None) -> Callable[[Any], tuple]:
    def convert(v: Any) -> tuple:
        if not isinstance(v, list) or (length is not None and len(v) != length):
            raise ValueError(f"not a list of {length or 'any number of'} items: {v!r}")
        return tuple(item(x) for x in v)
    return convert


def _matrix(v: Any) -> np.ndarray:
    array = np.asarray(v, dtype=np.float32)
    if array.ndim != 2 or not np.all(np.isfinite(array)):
        raise ValueError("not a 2-D list of finite numbers")
    return array


_TEXT = ("training_config", "training_config_hash", "model_id")   # the config is JSON already
_DECODERS: dict[str, Callable[[Any], Any]] = {
    "format_version": _int, "memory_frames": _int, "columns": _int,
    "band_rows": _tuple(_int, 2), "depth_range": _tuple(_float, 2),
    "ir_sections": _tuple(_tuple(_int, 2)), "ir_bearings_deg": _tuple(_float),
    "ir_threshold": _float, "action_names": _tuple(_str),
    "action_velocities": _tuple(_tuple(_float, 2)), "control_period_s": _float,
    "observation_scale": _float, "training_config": _str, "training_config_hash": _str,
    "model_id": _str, "probe_input": _matrix, "probe_output": _matrix,
}


def _encode(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray):
        value = value.tolist()   # float32 -> exact double, whose repr round-trips exactly
    return json.dumps(value)


def _decode(props: dict[str, str], name: str, source: str) -> Any:
    key = PROP_PREFIX + name
    if key not in props:
        raise _refuse(source, f"metadata {key}", "a value", "no such key")
    try:
        return _DECODERS[name](props[key] if name in _TEXT else json.loads(props[key]))
    except ValueError as error:   # json.JSONDecodeError is a ValueError
        raise _refuse(source, f"metadata {key}", "a valid value",
                      f"{props[key][:60]!r} ({error})") from None


def _check_version(version: int, source: str) -> None:
    if version > FORMAT_VERSION:
        raise _refuse(source, "metadata format_version", f"<= {FORMAT_VERSION} (this controller)",
                      f"{version} (model): the model uses a newer format; update the controller")
    if version < 1:
        raise _refuse(source, "metadata format_version", ">= 1", version)


def _check_consistency(m: ModelMetadata, source: str) -> None:
    """The metadata agrees with itself; agreement with the controller is check_contract's."""
    n_ir, n_act = len(m.ir_sections), len(m.action_names)
    for name, expected, found, ok in [
        ("memory_frames", ">= 0", m.memory_frames, m.memory_frames >= 0),
        ("columns", ">= 1", m.columns, m.columns >= 1),
        ("ir_bearings_deg", f"{n_ir} (one per ir_section)", len(m.ir_bearings_deg),
         len(m.ir_bearings_deg) == n_ir),
        ("action_velocities", f"{n_act} (one per action name)", len(m.action_velocities),
         len(m.action_velocities) == n_act),
        ("observation_scale", "> 0", m.observation_scale, m.observation_scale > 0),
        ("control_period_s", "> 0", m.control_period_s, m.control_period_s > 0),
    ]:
        if not ok:
            raise _refuse(source, f"metadata {name}", expected, found)


def _plain(value: Any) -> Any:
    """Tuples print as tuples whether the caller's config held lists or tuples."""
    return tuple(_plain(v) for v in value) if isinstance(value, (tuple, list)) else value


def _same(a: Any, b: Any) -> bool:
    """Exact for integers; floats within rounding, so 1 / 5.0 Hz matches a stored 0.2."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def check_contract(metadata: ModelMetadata, expected: ExpectedContract, source: str) -> None:
    pairs = [(f.name, getattr(expected, f.name), getattr(metadata, f.name))
             for f in fields(expected) if f.name != "n_actions"]
    pairs.append(("n_actions (action_names)", expected.n_actions, len(metadata.action_names)))
    for name, wanted, found in pairs:
        wanted, found = _plain(wanted), _plain(found)
        if not _same(wanted, found):
            raise _refuse(source, f"metadata {name}", f"{wanted} (controller config)",
                          f"{found} (model)")


# --- building ------------------------------------------------------------------------

def _check_weights(weights: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
    if not weights:
        raise ValueError("weights: expected at least one (W, b) layer, found none")
    for i, (w, b) in enumerate(weights):
        w, b = np.asarray(w), np.asarray(b)
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise ValueError(f"layer fc{i}: expected W [out, in] and b [out], found "
                             f"W {w.shape} and b {b.shape}")
        if i and w.shape[1] != np.asarray(weights[i - 1][0]).shape[0]:
            raise ValueError(f"layer fc{i}: expected {np.asarray(weights[i - 1][0]).shape[0]} "
                             f"inputs (fc{i - 1}'s outputs), found {w.shape[1]}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError(f"layer fc{i}: expected finite weights, found NaN or Inf")


def build_q_network(weights: Sequence[tuple[np.ndarray, np.ndarray]],
                    metadata: ModelMetadata | None) -> onnx.ModelProto:
    """Gemm(+Relu) per layer, W stored [out, in] with transB=1: torch.nn.Linear's layout,
    so torch and numpy learners exchange weights without a transpose."""
    _check_weights(weights)
    width, n_out = np.asarray(weights[0][0]).shape[1], np.asarray(weights[-1][0]).shape[0]
    nodes, initializers, x = [], [], INPUT_NAME
    for i, (w, b) in enumerate(weights):
        initializers += [numpy_helper.from_array(np.asarray(w, dtype=np.float32), f"fc{i}.weight"),
                         numpy_helper.from_array(np.asarray(b, dtype=np.float32), f"fc{i}.bias")]
        last = i == len(weights) - 1
        y = OUTPUT_NAME if last else f"fc{i}"
        nodes.append(helper.make_node("Gemm", [x, f"fc{i}.weight", f"fc{i}.bias"], [y],
                                      name=f"fc{i}", transB=1))
        if not last:
            nodes.append(helper.make_node("Relu", [y], [f"relu{i}"], name=f"relu{i}"))
            y = f"relu{i}"
        x = y
    graph = helper.make_graph(
        nodes, "mmqn_q_network",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", width])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", n_out])],
        initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mmqn", ir_version=IR_VERSION)
    if metadata is not None:
        helper.set_model_props(model, metadata.to_props())
    return model


def read_weights(model: onnx.ModelProto, source: str = IN_MEMORY) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (W [out, in], b [out]) layers back from the fc{i} initializers, as float32 copies."""
    tensors = {t.name: t for t in model.graph.initializer}
    layers = []
    while f"fc{len(layers)}.weight" in tensors:
        i = len(layers)
        if f"fc{i}.bias" not in tensors:
            raise _refuse(source, f"initializer fc{i}.bias", "present beside its weight", "missing")
        layers.append(tuple(np.array(numpy_helper.to_array(tensors[f"fc{i}.{part}"]),
                                     dtype=np.float32) for part in ("weight", "bias")))
    if not layers:
        raise _refuse(source, "initializer fc0.weight", "fc{i}.weight/bias layers", "none")
    return layers  # type: ignore[return-value]


def weights_digest(weights: Sequence[tuple[np.ndarray, np.ndarray]]) -> str:
    """sha256 over each layer's shape and little-endian float32 bytes, in order."""
    digest = hashlib.sha256()
    for w, b in weights:
        for array in (w, b):
            a = np.ascontiguousarray(array, dtype="<f4")
            digest.update(repr(a.shape).encode())
            digest.update(a.tobytes())
    return digest.hexdigest()


def model_id_for(weights: Sequence[tuple[np.ndarray, np.ndarray]]) -> str:
    return "mmqn-" + weights_digest(weights)[:12]


def config_hash(training_config: str) -> str:
    return hashlib.sha256(training_config.encode("utf-8")).hexdigest()


def compute_probe(weights: Sequence[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator,
                  rows: int = PROBE_ROWS, high: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Scaled inputs uniform in [0, high) (ranges / max_range lie in [0, 1]) and the
    Q-values onnxruntime's CPU provider gives for them: the reference every other
    provider is held to."""
    width = np.asarray(weights[0][0]).shape[1]
    probe_input = rng.uniform(0.0, high, size=(rows, width)).astype(np.float32)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(build_q_network(weights, None).SerializeToString(), options,
                                   providers=["CPUExecutionProvider"])
    return probe_input, session.run([OUTPUT_NAME], {INPUT_NAME: probe_input})[0]


def build_metadata(weights: Sequence[tuple[np.ndarray, np.ndarray]], contract: ExpectedContract,
                   *, training_config: str, action_velocities: Sequence[tuple[float, float]],
                   rng: np.random.Generator,
                   action_names: tuple[str, ...] = ("left", "right", "forward"),
                   ir_bearings_deg: tuple[float, ...] = (30.0, 0.0, -30.0),
                   observation_scale: float | None = None) -> ModelMetadata:
    """The metadata for `contract`, which the same contract then accepts. Speeds are the
    caller's (the paper gives none); hash, model id and probe are derived here so that
    they cannot disagree with the weights and config."""
    scale = 1.0 / contract.depth_range[1] if observation_scale is None else observation_scale
    probe_input, probe_output = compute_probe(weights, rng, high=contract.depth_range[1] * scale)
    layout = {f.name: _plain(getattr(contract, f.name)) for f in fields(contract)
              if f.name != "n_actions"}
    metadata = ModelMetadata(
        format_version=FORMAT_VERSION, ir_bearings_deg=tuple(ir_bearings_deg),
        action_names=tuple(action_names), action_velocities=_plain(action_velocities),
        observation_scale=scale, training_config=training_config,
        training_config_hash=config_hash(training_config), model_id=model_id_for(weights),
        probe_input=probe_input, probe_output=probe_output, **layout)
    _check_consistency(metadata, "build_metadata")
    return metadata


def save_model(model: onnx.ModelProto, path: str | os.PathLike[str]) -> None:
    """Atomic: a reader sees the old file or the new one, never half of one."""
    target = Path(path)
    if target.is_dir():
        raise _refuse(str(target), "model path", "a file path", "a directory")
    if not target.parent.is_dir():
        raise _refuse(str(target), "parent directory", "an existing directory", "none")
    data = model.SerializeToString()
    if len(data) > MAX_MODEL_BYTES:
        raise _refuse(str(target), "model size", f"<= {MAX_MODEL_BYTES} bytes", f"{len(data)} bytes")
    fd, temp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, target)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself must survive a power cut
    finally:
        os.close(dir_fd)


# --- checking ------------------------------------------------------------------------

def _all_graphs(graph: onnx.GraphProto) -> Iterator[onnx.GraphProto]:
    yield graph
    for node in graph.node:
        for attribute in node.attribute:
            for sub in ([attribute.g] if attribute.HasField("g") else []) + list(attribute.graphs):
                yield from _all_graphs(sub)


def _all_tensors(graph: onnx.GraphProto) -> Iterator[onnx.TensorProto]:
    for g in _all_graphs(graph):
        yield from g.initializer
        for sparse in g.sparse_initializer:
            yield from (sparse.values, sparse.indices)
        for node in g.node:
            for attribute in node.attribute:
                if attribute.HasField("t"):
                    yield attribute.t
                yield from attribute.tensors


def _check_structure(model: onnx.ModelProto, source: str) -> None:
    for tensor in _all_tensors(model.graph):
        if tensor.data_location == TensorProto.EXTERNAL or len(tensor.external_data):
            raise _refuse(source, f"tensor {tensor.name!r}", "data inside the file",
                          "external data (data_location EXTERNAL)")
    nodes = [node for g in _all_graphs(model.graph) for node in g.node]
    for node in nodes:
        if node.domain not in DEFAULT_DOMAINS:
            raise _refuse(source, f"node {node.name or node.op_type!r} domain",
                          "the default ONNX domain ('' or 'ai.onnx')", repr(node.domain))
    if len(nodes) > MAX_NODES:
        raise _refuse(source, "graph size", f"<= {MAX_NODES} nodes", f"{len(nodes)} nodes")
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as error:
        raise _refuse(source, "onnx checker", "a valid model",
                      str(error).strip().splitlines()[0]) from None


def _dims(value_info: onnx.ValueInfoProto) -> list[int | str | None]:
    shape = value_info.type.tensor_type.shape
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or None) for d in shape.dim]


def _check_io(value_info: onnx.ValueInfoProto, role: str, width: int,
              describe: Callable[[Any], str], source: str) -> None:
    where = f"{role} {value_info.name!r}"
    if value_info.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise _refuse(source, f"{where} dtype", "float32",
                      TensorProto.DataType.Name(value_info.type.tensor_type.elem_type))
    dims = _dims(value_info)
    if len(dims) != 2 or isinstance(dims[0], int):
        raise _refuse(source, f"{where} shape", f"[batch, {width}] with a symbolic batch", dims)
    if dims[1] != width:
        raise _refuse(source, f"{where} width", f"{describe(width)} (controller config)",
                      f"{describe(dims[1])} (model)")


def _check_graph_io(model: onnx.ModelProto, expected: ExpectedContract, source: str) -> None:
    initializers = {t.name for t in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in initializers]
    if [i.name for i in inputs] != [INPUT_NAME]:
        raise _refuse(source, "graph inputs", [INPUT_NAME], [i.name for i in inputs])
    if [o.name for o in model.graph.output] != [OUTPUT_NAME]:
        raise _refuse(source, "graph outputs", [OUTPUT_NAME], [o.name for o in model.graph.output])
    columns = expected.columns

    def frames(width: Any) -> str:
        # A width is a frame count in disguise: say so, the user configured frames.
        if isinstance(width, int) and width % columns == 0:
            return f"{width} ({columns} columns x {width // columns} memory frames)"
        return str(width)

    _check_io(inputs[0], "input", expected.width, frames, source)
    _check_io(model.graph.output[0], "output", expected.n_actions, lambda n: f"{n} actions", source)


def _check_probe(metadata: ModelMetadata, width: int, n_actions: int, source: str) -> None:
    k = metadata.probe_input.shape[0]
    if k < 1 or metadata.probe_input.shape != (k, width):
        raise _refuse(source, "metadata probe_input shape", f"[k >= 1, {width}]",
                      list(metadata.probe_input.shape))
    if metadata.probe_output.shape != (k, n_actions):
        raise _refuse(source, "metadata probe_output shape", f"[{k}, {n_actions}]",
                      list(metadata.probe_output.shape))


def check_model(model: onnx.ModelProto, expected: ExpectedContract, source: str = IN_MEMORY,
                metadata: ModelMetadata | None = None) -> ModelMetadata:
    """Every check after parsing, in check_model_file's order. With `metadata` given (a
    model built in memory by the learner), the model's own props, if any, must equal it."""
    if model.ByteSize() > MAX_MODEL_BYTES:
        raise _refuse(source, "model size", f"<= {MAX_MODEL_BYTES} bytes", f"{model.ByteSize()} bytes")
    _check_structure(model, source)
    _check_graph_io(model, expected, source)
    props = {p.key: p.value for p in model.metadata_props}
    has_props = any(key.startswith(PROP_PREFIX) for key in props)
    if metadata is None and not has_props:
        raise _refuse(source, "metadata", f"{PROP_PREFIX}* metadata_props", "none")
    if metadata is None:
        metadata = ModelMetadata.from_props(props, source)
    else:
        _check_version(metadata.format_version, source)
        _check_consistency(metadata, source)
        if has_props and ModelMetadata.from_props(props, source) != metadata:
            raise _refuse(source, "metadata", "the model's metadata_props to equal the metadata "
                          "given", "different values")
    if config_hash(metadata.training_config) != metadata.training_config_hash:
        raise _refuse(source, "metadata training_config_hash",
                      f"{config_hash(metadata.training_config)} (sha256 of training_config)",
                      metadata.training_config_hash)
    check_contract(metadata, expected, source)
    _check_probe(metadata, expected.width, expected.n_actions, source)
    return metadata


def check_model_file(path: str | os.PathLike[str],
                     expected: ExpectedContract) -> tuple[onnx.ModelProto, ModelMetadata]:
    source = str(path)
    target = Path(path)
    if not target.exists():
        raise _refuse(source, "model file", "an existing file", "nothing at that path")
    if target.is_dir():
        raise _refuse(source, "model file", "a file", "a directory")
    size = target.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise _refuse(source, "model size", f"<= {MAX_MODEL_BYTES} bytes", f"{size} bytes")
    data = target.read_bytes()
    model = onnx.ModelProto()
    try:
        # From bytes, never onnx.load(path): that would follow external-data paths.
        model.ParseFromString(data)
        parsed = model.HasField("graph") and model.ir_version > 0 and len(model.opset_import) > 0
    except Exception:  # protobuf raises DecodeError or RuntimeError depending on backend
        parsed = False
    if not parsed:
        raise _refuse(source, "file format", "an ONNX model", "not an ONNX model")
    return model, check_model(model, expected, source)
