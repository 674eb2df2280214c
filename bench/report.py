"""Benchmark results: a table on stdout and bench/results/latest.json."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controller.validation import write_atomic


@dataclass(frozen=True)
class Result:
    name: str
    value: float
    unit: str
    baseline: str
    baseline_value: float
    ratio: float           # value / baseline_value
    budget: str | None     # e.g. ">= 400" in `unit`, None when the figure is reported only
    within_budget: bool | None


def result(name: str, value: float, unit: str, baseline: str, baseline_value: float,
           budget: str | None = None) -> Result:
    ok = None
    if budget is not None:
        op, limit = budget.split()
        ok = {">=": value >= float(limit), "<=": value <= float(limit)}[op]
    ratio = value / baseline_value if baseline_value else float("nan")
    return Result(name, float(value), unit, baseline, float(baseline_value), float(ratio), budget, ok)


def timings(fn: Callable[[], object], repeats: int, warmup: int = 3,
            between: Callable[[], object] | None = None) -> np.ndarray:
    """Seconds per call, one sample per call; `between()`, if given, runs untimed before each."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for k in range(repeats):
        if between is not None:
            between()
        t0 = time.perf_counter()
        fn()
        out[k] = time.perf_counter() - t0
    return out


def print_table(results: list[Result]) -> None:
    header = f"{'figure':32} {'value':>11} {'unit':8} {'baseline':34} {'base value':>11} {'ratio':>7}  budget"
    print(header)
    print("-" * len(header))
    for r in results:
        verdict = "" if r.within_budget is None else ("ok" if r.within_budget else "OVER BUDGET")
        budget = f"{r.budget} {verdict}" if r.budget else ""
        print(f"{r.name:32} {r.value:11.3f} {r.unit:8} {r.baseline:34} {r.baseline_value:11.3f} "
              f"{r.ratio:7.2f}  {budget}")


def write_json(results: list[Result], path: Path) -> None:
    """Atomically: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps([asdict(r) for r in results], indent=2) + "\n")
