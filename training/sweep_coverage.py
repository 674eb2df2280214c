"""Each sweep run's final network on validation maps: coverage beside Figure 6's reward.

The paper's Figure 6 plots the average reward per step, which pays for moving safely, not for
new ground (docs/reward.md). A sweep run that has finished training is exported to ONNX
(`mmqn export`'s checks) and evaluated as `mmqn eval` runs a model, behind the shield, on
held-out maps that models are chosen on: by default `VALIDATION_SEEDS`, neither the
evaluation's maps nor the tests'. The figures land in the run's `coverage.json`, with the
settings they were measured with, so a sweep resumed with other settings measures again.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from controller.validation import write_atomic
from hil_sim.world.maps import HELDOUT_SEEDS, VALIDATION_SEEDS

COVERAGE_FILE = "coverage.json"
MODEL_FILE = "mmqn.onnx"
FIGURES = ("coverage", "collisions_per_1000", "left_start_room", "rooms_visited")


@dataclass(frozen=True)
class CoverageSpec:
    """`mmqn eval --first-map-seed FIRST --episodes EPISODES --steps STEPS`, the shield on: one
    map of HELDOUT_SEEDS from FIRST per episode, the five families in turn."""
    episodes: int = 20
    steps: int = 1500
    first_map_seed: int = VALIDATION_SEEDS.start

    @property
    def map_seeds(self) -> range:
        return range(self.first_map_seed, HELDOUT_SEEDS.stop)


def coverage_path(run: Path) -> Path:
    return Path(run) / COVERAGE_FILE


def measured(run: Path, spec: CoverageSpec) -> dict | None:
    """The run's coverage figures if they were measured with `spec`, else None (none yet,
    other settings, or a file that cannot be read: measured again, and replaced)."""
    try:
        data = json.loads(coverage_path(run).read_text())
        return data if data.get("spec") == asdict(spec) else None
    except (OSError, ValueError, AttributeError):
        return None


def measure(run: Path, spec: CoverageSpec, commit_turns: bool = True) -> dict:
    """Export the run's final network to run/mmqn.onnx and evaluate it; coverage.json is written
    whole or not at all. commit_turns: drive it through the turn commitment (as the controller
    does), or not, for a run trained without it."""
    from training.eval_policies import evaluate, onnx_candidate
    from training.export import export

    run = Path(run)
    report = export(run, run / MODEL_FILE)
    candidate = replace(onnx_candidate(report.path, commit_turns=commit_turns), shield_modes=(True,))
    row = evaluate([candidate], spec.episodes, spec.steps, map_seeds=spec.map_seeds)[0]
    data = {"spec": asdict(spec), "model_id": report.model_id, "commit_turns": commit_turns,
            **{key: row[key] for key in FIGURES}}
    write_atomic(coverage_path(run), json.dumps(data, indent=1) + "\n")
    return data


def ci95_half(values: list[float]) -> float:
    """Half the 95% confidence interval of the mean over seeds (normal approximation, as
    Figure 6's bands): 0 for one seed, which has no spread."""
    if len(values) < 2:
        return 0.0
    return float(1.96 * np.std(values, ddof=1) / np.sqrt(len(values)))


def summarise_coverage(runs: list[Path], spec: CoverageSpec) -> dict | None:
    """Mean and 95% CI over the seeds measured with `spec`, with each seed's figures; None if
    none of `runs` was."""
    found = [data for data in (measured(run, spec) for run in runs) if data is not None]
    if not found:
        return None
    out: dict = {"runs": len(found), "spec": asdict(spec)}
    for key in FIGURES:
        values = [float(d[key]) for d in found if d[key] is not None]
        out[key] = {"mean": float(np.mean(values)) if values else None, "ci95": ci95_half(values),
                    "per_seed": values}
    return out
