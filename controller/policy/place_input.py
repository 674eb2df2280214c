"""The optional place input of a model (docs/design.md §6): what the network is fed beside the
perception stack, as the model file declares it in `mmqn.place_input`.

One kind so far, "visits-v1": a cells x cells egocentric crop of where the robot has been
(controller/navigation/visits.py builds it), each value in [0, 1), appended after the stack. Its
parameters are part of the policy like the memory size is: the same weights fed a 7x7 crop, or
visits that fade in 60 s instead of 120 s, are a different policy that no number would flag, so
the file carries them and the controller refuses a model whose place input it cannot feed.

The stored value is JSON text: "none" (or "", or no key in a format-1 file) for no place input,
else an object such as {"cell_m": 0.5, "cells": 9, "drift_m": 50.0, "half_life_s": 120.0,
"kind": "visits-v1"}.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

PLACE_KINDS = ("visits-v1",)
MAX_PLACE_CELLS = 31          # 961 inputs: beyond that the crop would outweigh the 400-wide stack
NO_PLACE_INPUT = "none"       # the canonical stored form of "no place input"
PLACE_KEY = "mmqn.place_input"


def _finite_positive(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0


def check_place_parameters(cells: object, cell_m: object, half_life_s: object, drift_m: object,
                           label: str) -> None:
    """The checks a visits grid's parameters share wherever they are given (a VisitConfig, a
    model file): ValueError naming `label`.field, the value and what was expected."""
    if not isinstance(cells, int) or isinstance(cells, bool) or cells < 1 or cells % 2 == 0 \
            or cells > MAX_PLACE_CELLS:
        raise ValueError(f"{label}cells = {cells!r}: expected an odd integer in [1, {MAX_PLACE_CELLS}] "
                         "(the robot's cell at the centre)")
    for name, value in (("cell_m", cell_m), ("half_life_s", half_life_s), ("drift_m", drift_m)):
        if not _finite_positive(value):
            raise ValueError(f"{label}{name} = {value!r}: expected a finite number > 0")


@dataclass(frozen=True)
class PlaceInput:
    """A declared place input; `width` values follow the stack in the network input."""
    kind: str = "visits-v1"
    cells: int = 9
    cell_m: float = 0.5
    half_life_s: float = 120.0
    drift_m: float = 50.0

    def __post_init__(self) -> None:
        if self.kind not in PLACE_KINDS:
            raise ValueError(f"kind = {self.kind!r}: expected one of {list(PLACE_KINDS)}")
        check_place_parameters(self.cells, self.cell_m, self.half_life_s, self.drift_m, "")
        for name in ("cell_m", "half_life_s", "drift_m"):
            object.__setattr__(self, name, float(getattr(self, name)))   # one canonical form

    @property
    def width(self) -> int:
        return self.cells * self.cells

    def describe(self) -> str:
        return f"{self.kind} {self.cells}x{self.cells} of {self.cell_m:g} m"


def encode_place_input(place: PlaceInput | None) -> str:
    return NO_PLACE_INPUT if place is None else json.dumps(asdict(place), sort_keys=True)


def decode_place_input(text: str) -> PlaceInput | None:
    """The stored text's place input; ValueError naming the key, the expected and the found."""
    if text.strip() in ("", NO_PLACE_INPUT):
        return None
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise ValueError(f"{PLACE_KEY}: expected {NO_PLACE_INPUT!r} or a JSON object with a kind in "
                         f"{list(PLACE_KINDS)}, found {text[:80]!r}")
    if value.get("kind") not in PLACE_KINDS:
        raise ValueError(f"{PLACE_KEY}: expected kind in {list(PLACE_KINDS)} (what this controller can "
                         f"feed), found kind {value.get('kind')!r}")
    wanted = {"kind", "cells", "cell_m", "half_life_s", "drift_m"}
    if set(value) != wanted:
        raise ValueError(f"{PLACE_KEY}: expected the keys {sorted(wanted)}, found {sorted(value)}")
    try:
        return PlaceInput(**value)
    except ValueError as error:
        raise ValueError(f"{PLACE_KEY}: {error}") from None
