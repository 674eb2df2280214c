"""The model contract's optional place input (mmqn.place_input, format 2; docs/design.md §6):
format-1 files load with none, a declared one widens the input and round-trips, and a kind or
parameters this controller cannot feed are refused naming the key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller.policy.contract import (
    FORMAT_VERSION,
    ExpectedContract,
    ModelError,
    check_model_file,
    declared_metadata,
    input_width,
)
from controller.policy.place_input import (
    MAX_PLACE_CELLS,
    PlaceInput,
    decode_place_input,
    encode_place_input,
)
from tests.model_helpers import make_model, refusal, with_props, write

PLACED = ExpectedContract(place_input=PlaceInput())      # 5 frames + a 9x9 visits crop
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "mmqn.onnx"


@pytest.fixture(scope="module")
def placed():
    return make_model(PLACED)


def visits(**changes: object) -> str:
    value: dict[str, object] = {"kind": "visits-v1", "cells": 9, "cell_m": 0.5, "half_life_s": 120.0,
                                "drift_m": 50.0}
    return json.dumps({**value, **changes})


# --- the format and the widths ----------------------------------------------------------

def test_format_2_adds_the_place_input():
    assert FORMAT_VERSION == 2


@pytest.mark.parametrize("place, width", [(None, 400), (PlaceInput(), 481), (PlaceInput(cells=7), 449),
                                          (PlaceInput(cells=1), 401)])
def test_the_input_widens_by_cells_squared(place, width):
    assert input_width(5, 80, place) == width
    assert ExpectedContract(place_input=place).width == width


def test_none_and_empty_decode_as_no_place_input_and_encode_as_none():
    assert decode_place_input("") is None and decode_place_input("none") is None
    assert encode_place_input(None) == "none"
    assert decode_place_input(encode_place_input(PlaceInput(cells=5))) == PlaceInput(cells=5)


# --- format 1 -----------------------------------------------------------------------------

def test_a_format_1_model_loads_with_no_place_input(tmp_path, tiny):
    v1 = with_props(tiny[0], format_version="1", place_input=None)
    assert not any(p.key == "mmqn.place_input" for p in v1.metadata_props)
    _, metadata = check_model_file(write(v1, tmp_path / "v1.onnx"), ExpectedContract())
    assert metadata.format_version == 1 and metadata.place is None and metadata.place_input == "none"


def test_the_shipped_model_is_format_1_with_no_place_input():
    metadata = declared_metadata(SHIPPED)
    assert metadata.format_version == 1 and metadata.place is None


def test_a_format_1_model_is_refused_by_a_controller_that_feeds_a_place_input(tmp_path, tiny):
    v1 = with_props(tiny[0], format_version="1", place_input=None)
    message = refusal(write(v1, tmp_path / "v1.onnx"), PLACED)
    assert "mmqn.place_input" in message and "found 400 (80 columns x 5 memory frames) (model)" in message


def test_a_format_2_model_must_carry_the_key(tmp_path, tiny):
    message = refusal(write(with_props(tiny[0], place_input=None), tmp_path / "nokey.onnx"))
    assert "metadata mmqn.place_input: expected a value, found no such key" in message


# --- a declared place input ---------------------------------------------------------------

def test_a_visits_model_round_trips_its_metadata_and_has_the_wider_input(tmp_path, placed):
    model, metadata, weights = placed
    assert weights[0][0].shape[1] == 481
    assert model.graph.input[0].type.tensor_type.shape.dim[1].dim_value == 481
    _, back = check_model_file(write(model, tmp_path / "visits.onnx"), PLACED)
    assert back == metadata and back.format_version == 2
    assert back.place == PlaceInput() and back.probe_input.shape == (8, 481)
    assert json.loads(back.place_input) == json.loads(visits())


def test_a_visits_model_is_refused_by_a_controller_without_one(tmp_path, placed):
    message = refusal(write(placed[0], tmp_path / "visits.onnx"), ExpectedContract())
    assert "expected 400 (80 columns x 5 memory frames) (controller config)" in message
    assert "found 481 (80 columns x 5 memory frames + 81 place cells (mmqn.place_input visits-v1" in message


@pytest.mark.parametrize("text, found", [
    (visits(kind="grid-v9"), "found kind 'grid-v9'"),
    (json.dumps({"cells": 9}), "found kind None"),
    ("[9, 0.5]", "found '[9, 0.5]'"),
    ("{not json", "found '{not json'"),
    (visits(extra=1), "found ['cell_m', 'cells', 'drift_m', 'extra', 'half_life_s', 'kind']"),
])
def test_refuses_a_kind_this_controller_cannot_feed(tmp_path, placed, text, found):
    message = refusal(write(with_props(placed[0], place_input=text), tmp_path / "kind.onnx"), PLACED)
    assert "metadata mmqn.place_input: expected" in message and found in message, message


@pytest.mark.parametrize("cells", [8, 0, -1, MAX_PLACE_CELLS + 2, 1001, 9.0, True, "9"])
def test_refuses_bad_cells_naming_the_key(tmp_path, placed, cells):
    message = refusal(write(with_props(placed[0], place_input=visits(cells=cells)), tmp_path / "c.onnx"), PLACED)
    assert f"metadata mmqn.place_input: cells = {cells!r}: expected an odd integer in [1, {MAX_PLACE_CELLS}]" \
        in message, message


@pytest.mark.parametrize("field, value", [("cell_m", 0.0), ("half_life_s", -1.0), ("drift_m", None)])
def test_refuses_bad_parameters_naming_the_key(tmp_path, placed, field, value):
    message = refusal(write(with_props(placed[0], place_input=visits(**{field: value})), tmp_path / "p.onnx"),
                      PLACED)
    assert f"metadata mmqn.place_input: {field} = {value!r}: expected a finite number > 0" in message


def test_refuses_parameters_other_than_the_controllers(tmp_path, placed):
    model = with_props(placed[0], place_input=visits(half_life_s=60.0))
    message = refusal(write(model, tmp_path / "hl.onnx"), PLACED)
    assert "metadata mmqn.place_input: expected" in message and '"half_life_s": 120.0' in message
    assert '"half_life_s": 60.0' in message and "(controller config)" in message and "(model)" in message


def test_refuses_a_width_mismatch_naming_the_key(tmp_path, tiny, placed):
    # The controller feeds a 9x9 crop; the model's graph is 400 wide (no place cells).
    message = refusal(write(tiny[0], tmp_path / "narrow.onnx"), PLACED)
    assert "input 'state' width: expected 481 (80 columns x 5 memory frames + 81 place cells " \
           "(mmqn.place_input visits-v1 9x9 of 0.5 m)) (controller config)" in message, message
    # A 7x7 model under a 9x9 controller: both sides' place cells are told.
    seven = make_model(ExpectedContract(place_input=PlaceInput(cells=7)))[0]
    message = refusal(write(seven, tmp_path / "seven.onnx"), PLACED)
    assert "found 449 (80 columns x 5 memory frames + 49 place cells (mmqn.place_input visits-v1 7x7" in message
    # The graph is 481 wide but its metadata declares none.
    message = refusal(write(with_props(placed[0], place_input="none"), tmp_path / "none.onnx"), PLACED)
    assert "metadata mmqn.place_input: expected {" in message and "found none (model)" in message


def test_refuses_a_probe_without_the_place_cells(tmp_path, placed):
    model = with_props(placed[0], probe_input=json.dumps([[0.0] * 400] * 8))
    assert "probe shapes: expected input [k >= 1, 481]" in refusal(write(model, tmp_path / "probe.onnx"), PLACED)


@pytest.mark.parametrize("kwargs, field", [({"kind": "visits-v2"}, "kind"), ({"cells": 4}, "cells"),
                                           ({"cell_m": float("nan")}, "cell_m")])
def test_place_input_refuses_bad_values_at_construction(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field} = "):
        PlaceInput(**kwargs)


def test_a_refused_model_is_a_model_error(tmp_path, placed):
    with pytest.raises(ModelError):
        check_model_file(write(with_props(placed[0], place_input=visits(cells=8)), tmp_path / "m.onnx"), PLACED)
