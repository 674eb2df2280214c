"""A run's learning curve: average reward per step and coverage of each episode."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from controller.validation import write_atomic


def plot_learning_curve(run: Path, path: Path, window: int = 5) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    with open(run / "progress.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["step"]) for r in rows])
    reward = np.array([float(r["episode_reward"]) / max(int(r["episode_length"]), 1) for r in rows])
    coverage = np.array([float(r["coverage"]) for r in rows])
    kernel = np.ones(min(window, len(rows))) / min(window, len(rows))
    fig = Figure(figsize=(10, 4))
    for k, (values, label) in enumerate(((reward, "average reward per step"), (coverage, "coverage of the episode"))):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.plot(steps, values, ".", alpha=0.35, label="episodes")
        if len(values) >= len(kernel):
            ax.plot(steps[len(kernel) - 1:], np.convolve(values, kernel, mode="valid"), label=f"mean of {len(kernel)}")
        ax.set_xlabel("training steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{run.name}: training episodes (1,000 steps, training maps, ε-greedy)")
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110))
