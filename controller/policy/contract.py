"""The model file contract (docs/design.md §6). The same weights fed 3 frames instead of 5, or at
10 Hz instead of 5, are a different policy that no number would flag, so the file carries
its observation contract and the controller refuses a mismatch, naming both values. Files
come from outside, so they are checked before onnxruntime sees them: size before reading,
no external data (onnxruntime would open other paths), default-domain operators only."""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np
import onnx
from google.protobuf.message import DecodeError
from onnx import TensorProto

from controller.errors import UserInputError
from controller.policy.place_input import PLACE_KEY, PlaceInput, decode_place_input, encode_place_input

Weights = Sequence[tuple[np.ndarray, np.ndarray]]   # (W [out, in], b [out]) per layer

FORMAT_VERSION = 2   # 2 added place_input; a format-1 file has none
MAX_MODEL_BYTES = 64 * 1024 * 1024   # the 400-512-256-3 network is 1.4 MB
MAX_NODES = 64
OPSET = 17
IR_VERSION = 8   # opset 17's; onnx's newest IR is refused by a Jetson's onnxruntime 1.23
INPUT_NAME = "state"
OUTPUT_NAME = "q_values"
PROP_PREFIX = "mmqn."
IN_MEMORY = "<in-memory model>"


class ModelError(UserInputError):
    """A model file or model that does not meet the contract; the message names the file."""


def _refuse(source: str, field: str, expected: object, found: object) -> ModelError:
    return ModelError(f"{source}: {field}: expected {expected}, found {found}")


def _check_size(size: int, source: str) -> None:
    if size > MAX_MODEL_BYTES:
        raise _refuse(source, "model size", f"<= {MAX_MODEL_BYTES} bytes", f"{size} bytes")


@dataclass(frozen=True)
class ExpectedContract:
    """What the controller's config requires of a model. Defaults: the paper's, at 5 Hz."""
    memory_frames: int = 5
    columns: int = 80
    band_rows: tuple[int, int] = (40, 60)
    depth_range: tuple[float, float] = (0.5, 5.0)
    ir_sections: tuple[tuple[int, int], ...] = ((0, 20), (20, 60), (60, 80))
    ir_threshold: float = 0.5
    control_period_s: float = 0.2
    n_actions: int = 3
    place_input: PlaceInput | None = None     # what this controller feeds after the stack, if anything

    @property
    def width(self) -> int:
        return input_width(self.memory_frames, self.columns, self.place_input)


def input_width(memory_frames: int, columns: int = 80, place: PlaceInput | None = None) -> int:
    """Memory size 0 is the paper's "current vector alone": one frame wide. A place input's
    cells x cells values follow the stack."""
    if memory_frames < 0 or columns < 1:
        raise UserInputError(f"memory_frames {memory_frames}, columns {columns}: expected "
                             "memory_frames >= 0 and columns >= 1")
    return columns * max(memory_frames, 1) + (0 if place is None else place.width)


@dataclass(frozen=True, eq=False)
class ModelMetadata:
    """Its type hints are the metadata schema: _convert checks each stored value against them."""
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
    place_input: str                          # JSON (place_input.py); "none" for none, as in format 1
    model_id: str
    probe_input: np.ndarray                   # float32 [k, width], already scaled
    probe_output: np.ndarray                  # float32 [k, n_actions]

    def __post_init__(self) -> None:
        # One canonical form (tuples, float not int, read-only float32 array copies), so
        # equal metadata gives equal props and frozen means frozen.
        for name, hint in get_type_hints(ModelMetadata).items():
            object.__setattr__(self, name, _convert(hint, getattr(self, name)))
        for name, per, n in (("ir_bearings_deg", "ir_section", len(self.ir_sections)),
                             ("action_velocities", "action name", len(self.action_names))):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{PROP_PREFIX}{name}: expected {n} (one per {per}), "
                                 f"found {len(getattr(self, name))}")
        if self.observation_scale <= 0:
            raise ValueError(f"{PROP_PREFIX}observation_scale: expected > 0, "
                             f"found {self.observation_scale}")
        object.__setattr__(self, "place_input", encode_place_input(decode_place_input(self.place_input)))

    @property
    def place(self) -> PlaceInput | None:
        """The declared place input, parsed (checked at construction)."""
        return decode_place_input(self.place_input)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ModelMetadata):
            return NotImplemented
        return self.to_props() == other.to_props()   # (and __hash__ is None: it holds arrays)

    def to_props(self) -> dict[str, str]:
        return {PROP_PREFIX + f.name: _encode(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_props(cls, props: dict[str, str], source: str) -> ModelMetadata:
        # format_version first: a newer format may have renamed every other key, and
        # "newer format" is the message that tells the user what to do.
        version = _decode(props, "format_version", int, source)
        if not 1 <= version <= FORMAT_VERSION:
            newer = version > FORMAT_VERSION
            raise _refuse(source, "metadata format_version",
                          f"<= {FORMAT_VERSION} (this controller)" if newer else ">= 1",
                          f"{version} (model)" + (": a newer format; update the controller" * newer))
        absent: dict[str, Any] = {"place_input": encode_place_input(None)} if version < 2 else {}  # format 1: none
        values = {name: absent[name] if name in absent and PROP_PREFIX + name not in props
                  else _decode(props, name, hint, source)
                  for name, hint in get_type_hints(cls).items()}
        try:
            return cls(**values)
        except ValueError as error:   # fields that disagree with each other
            raise ModelError(f"{source}: metadata {error}") from None


def _convert(hint: Any, value: Any) -> Any:
    """`value` (as JSON decodes it, or as a caller passed it) in the form `hint` names."""
    if hint is np.ndarray:
        array = np.array(value, dtype=np.float32, order="C", copy=True)
        if array.ndim != 2 or not np.all(np.isfinite(array)):
            raise ValueError("not a 2-D array of finite numbers")
        array.setflags(write=False)
        return array
    if get_origin(hint) is tuple:
        args = get_args(hint)
        variadic = args[-1] is Ellipsis
        if not isinstance(value, (list, tuple)) or (not variadic and len(value) != len(args)):
            raise ValueError(f"not a list of {'any number of' if variadic else len(args)} "
                             f"items: {value!r}")
        return tuple(_convert(a, v) for a, v in zip(args[:1] * len(value) if variadic else args,
                                                    value, strict=False))
    number = isinstance(value, (int, float) if hint is float else int) and \
        not isinstance(value, bool)
    if not (isinstance(value, str) if hint is str else number) or \
            (hint is float and not math.isfinite(value)):
        raise ValueError(f"not a finite {hint.__name__}: {value!r}")
    return hint(value)


def _encode(value: Any) -> str:
    if isinstance(value, str):
        return value   # free text as is: the training config is JSON already
    if isinstance(value, np.ndarray):
        value = value.tolist()   # float32 -> exact double, whose repr round-trips exactly
    return json.dumps(value)


def _decode(props: dict[str, str], name: str, hint: Any, source: str) -> Any:
    key = PROP_PREFIX + name
    if key not in props:
        raise _refuse(source, f"metadata {key}", "a value", "no such key")
    try:
        return _convert(hint, props[key] if hint is str else json.loads(props[key]))
    except ValueError as error:   # json.JSONDecodeError is a ValueError
        raise _refuse(source, f"metadata {key}", "a valid value",
                      f"{props[key][:60]!r} ({error})") from None


def _same(a: Any, b: Any) -> bool:
    """Exact for integers; floats within rounding, so 1 / 5.0 Hz matches a stored 0.2."""
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=False))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def check_contract(metadata: ModelMetadata, expected: ExpectedContract, source: str) -> None:
    pairs = [(f.name, getattr(expected, f.name), getattr(metadata, f.name))
             for f in fields(expected) if f.name not in ("n_actions", "place_input")]
    pairs.append(("n_actions (action_names)", expected.n_actions, len(metadata.action_names)))
    for name, wanted, found in pairs:
        if not _same(wanted, found):
            raise _refuse(source, f"metadata {name}", f"{wanted} (controller config)",
                          f"{found} (model)")
    wanted_place = encode_place_input(expected.place_input)
    if wanted_place != metadata.place_input:   # both canonical JSON: exact, floats as stored
        raise _refuse(source, f"metadata {PLACE_KEY}", f"{wanted_place} (controller config)",
                      f"{metadata.place_input} (model)")


def config_hash(training_config: str) -> str:
    return hashlib.sha256(training_config.encode("utf-8")).hexdigest()


def _check_structure(model: onnx.ModelProto, source: str) -> None:
    graph = model.graph
    attributes = [a for node in graph.node for a in node.attribute]
    sparse = [t for s in graph.sparse_initializer for t in (s.values, s.indices)]
    in_nodes = [t for a in attributes for t in ([a.t] if a.HasField("t") else []) + list(a.tensors)]
    for tensor in [*graph.initializer, *sparse, *in_nodes]:
        if tensor.data_location == TensorProto.EXTERNAL or len(tensor.external_data):
            raise _refuse(source, f"tensor {tensor.name!r}", "data inside the file",
                          "external data (data_location EXTERNAL)")
    for node in graph.node:
        if node.domain not in ("", "ai.onnx"):
            raise _refuse(source, f"node {node.name or node.op_type!r} domain",
                          "the default ONNX domain ('' or 'ai.onnx')", repr(node.domain))
    if len(graph.node) > MAX_NODES:
        raise _refuse(source, "graph size", f"<= {MAX_NODES} nodes", f"{len(graph.node)} nodes")
    # An MLP needs no control flow; refusing subgraphs keeps the checks above complete.
    if any(a.HasField("g") or len(a.graphs) for a in attributes):
        raise _refuse(source, "graph", "a flat graph", "a subgraph (If, Loop or Scan body)")
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as error:
        raise _refuse(source, "onnx checker", "a valid model",
                      " ".join(str(error).split())[:300]) from None


def _frames(width: Any, columns: int, place: PlaceInput | None = None) -> str:
    # A width is a frame count in disguise, and the user configured frames: say both, and
    # the place cells of the side (controller or model) that declares a place input.
    cells = 0 if place is None else place.width
    if isinstance(width, int) and width > cells and (width - cells) % columns == 0:
        extra = "" if place is None else f" + {cells} place cells ({PLACE_KEY} {place.describe()})"
        return f"{width} ({columns} columns x {(width - cells) // columns} memory frames{extra})"
    return str(width)


def _declared_place(model: onnx.ModelProto) -> PlaceInput | None:
    """The place input the model's metadata declares, if it parses: only to describe its width
    (the metadata checks that follow refuse one that does not parse)."""
    text = next((p.value for p in model.metadata_props if p.key == PLACE_KEY), "")
    try:
        return decode_place_input(text)
    except ValueError:
        return None


def _check_graph_io(model: onnx.ModelProto, expected: ExpectedContract, source: str) -> None:
    initializers = {t.name for t in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in initializers]
    ours, theirs = expected.place_input, _declared_place(model)
    for role, found, name, width, describe in (
            ("input", inputs, INPUT_NAME, expected.width,
             lambda w, place: _frames(w, expected.columns, place)),
            ("output", list(model.graph.output), OUTPUT_NAME, expected.n_actions, lambda w, _: str(w))):
        if [v.name for v in found] != [name]:
            raise _refuse(source, f"graph {role}s", [name], [v.name for v in found])
        where, tensor_type = f"{role} {name!r}", found[0].type.tensor_type
        if tensor_type.elem_type != TensorProto.FLOAT:
            raise _refuse(source, f"{where} dtype", "float32",
                          TensorProto.DataType.Name(tensor_type.elem_type))
        dims = [d.dim_value if d.HasField("dim_value") else (d.dim_param or None)
                for d in tensor_type.shape.dim]
        if len(dims) != 2 or isinstance(dims[0], int):
            raise _refuse(source, f"{where} shape", f"[batch, {width}] with a symbolic batch", dims)
        if dims[1] != width:   # each width told as its side's frames and place cells
            raise _refuse(source, f"{where} width", f"{describe(width, ours)} (controller config)",
                          f"{describe(dims[1], theirs)} (model)")


def check_model(model: onnx.ModelProto, expected: ExpectedContract,
                source: str = IN_MEMORY) -> ModelMetadata:
    """Every check after parsing, in check_model_file's order; the model's metadata."""
    _check_size(model.ByteSize(), source)
    _check_structure(model, source)
    _check_graph_io(model, expected, source)
    props = {p.key: p.value for p in model.metadata_props}
    if not any(key.startswith(PROP_PREFIX) for key in props):
        raise _refuse(source, "metadata", f"{PROP_PREFIX}* metadata_props", "none")
    metadata = ModelMetadata.from_props(props, source)
    if config_hash(metadata.training_config) != metadata.training_config_hash:
        raise _refuse(source, "metadata training_config_hash",
                      f"{config_hash(metadata.training_config)} (sha256 of training_config)",
                      metadata.training_config_hash)
    check_contract(metadata, expected, source)
    shapes = (metadata.probe_input.shape, metadata.probe_output.shape)
    k = shapes[0][0]
    if k < 1 or shapes != ((k, expected.width), (k, expected.n_actions)):
        raise _refuse(source, "metadata probe shapes",
                      f"input [k >= 1, {expected.width}] and output [k, {expected.n_actions}]",
                      f"{list(shapes[0])} and {list(shapes[1])}")
    return metadata


def read_model_file(path: str | os.PathLike[str]) -> onnx.ModelProto:
    """The checks before parsing (a file, its size) and the parse: an ONNX model, or a
    ModelError naming the file (random bytes, a truncated file)."""
    source, target = str(path), Path(path)
    if not target.exists():
        raise _refuse(source, "model file", "an existing file", "nothing at that path")
    if target.is_dir():
        raise _refuse(source, "model file", "a file", "a directory")
    _check_size(target.stat().st_size, source)
    model = onnx.ModelProto()
    try:   # from bytes, never onnx.load(path): that would follow external-data paths
        model.ParseFromString(target.read_bytes())
    except (DecodeError, RuntimeError, ValueError):   # which one depends on the protobuf backend
        model.Clear()
    if not (model.HasField("graph") and model.ir_version > 0 and model.opset_import):
        raise _refuse(source, "file format", "an ONNX model", "not an ONNX model")
    return model


def check_model_file(path: str | os.PathLike[str],
                     expected: ExpectedContract) -> tuple[onnx.ModelProto, ModelMetadata]:
    model = read_model_file(path)
    return model, check_model(model, expected, str(path))


def declared_metadata(path: str | os.PathLike[str]) -> ModelMetadata:
    """A model file's own metadata, decoded and checked in itself but not against a contract:
    for a tool comparing models of any memory size, which reads the size here first."""
    model = read_model_file(path)
    props = {p.key: p.value for p in model.metadata_props}
    if not any(key.startswith(PROP_PREFIX) for key in props):
        raise _refuse(str(path), "metadata", f"{PROP_PREFIX}* metadata_props", "none")
    return ModelMetadata.from_props(props, str(path))
