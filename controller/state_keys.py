"""Namespaced state dictionaries: how a component's arrays are saved under a prefix inside its
owner's state (`perceiver.columns.x`, `stack.frames`, `q.fc0.weight`) and read back out.

One implementation, so no caller counts characters to cut a prefix off.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

V = TypeVar("V")


def with_prefix(prefix: str, state: Mapping[str, V]) -> dict[str, V]:
    """`state` with every key under `prefix` (which ends in its separator, e.g. "stack.")."""
    return {prefix + key: value for key, value in state.items()}


def under_prefix(state: Mapping[str, V], prefix: str) -> dict[str, V]:
    """The entries of `state` saved under `prefix`, with the prefix taken off their keys."""
    return {key.removeprefix(prefix): value for key, value in state.items() if key.startswith(prefix)}
