"""Output a user reads as trouble when nothing is wrong (issue 14, item 8): pybullet's build-time
banner, `loss=nan` before learning starts, "± 0.000" for one seed, a legend without the shading."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _stderr_of(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stderr


def test_importing_the_world_prints_no_pybullet_banner_and_stderr_still_works():
    # The control: pybullet itself prints the banner from C, on fd 2, so only an fd-level
    # redirect can hide it (if a pybullet release drops it, this line says so).
    assert "build time" in _stderr_of("import pybullet")
    err = _stderr_of("import os, sys\n"
                     "import hil_sim.world.physics, hil_sim.world.sensors\n"
                     "print('python stderr after', file=sys.stderr, flush=True)\n"
                     "os.write(2, b'fd 2 after\\n')\n")
    assert "build time" not in err
    assert err.splitlines() == ["python stderr after", "fd 2 after"]


def test_the_progress_bar_shows_a_dash_until_a_figure_exists():
    from training.train import progress_postfix

    nan = float("nan")
    assert progress_postfix(nan, nan, 1.0) == {"episode_reward": "–", "loss": "–", "eps": "1.00"}
    assert progress_postfix(-12.345, 0.01234, 0.1) == {"episode_reward": "-12.3", "loss": "0.012", "eps": "0.10"}
    assert "nan" not in str(progress_postfix(nan, math.inf, 0.5))


def _summary(runs: int) -> dict:
    return {"steps": [1.0], "seeds": list(range(runs)),
            "memory": {"5": {"runs": runs, "mean": [0.1], "ci95": [0.0 if runs == 1 else 0.02],
                             "final_mean": 0.1234, "final_ci95": 0.0 if runs == 1 else 0.0213}}}


def test_a_one_seed_sweep_prints_no_spread():
    from training.sweep import final_table, seeds_text

    one = final_table(_summary(1))
    assert "±" not in one[1] and "one seed" in one[1] and "0.123" in one[1]
    assert final_table(_summary(3))[1].endswith("0.123 ± 0.021")
    assert (seeds_text(1), seeds_text(3)) == ("one seed", "3 seeds")


def _legend_labels(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def test_the_trajectory_legend_names_the_visited_cells():
    from hil_sim.standin.summary import run_figure
    from tests.worlds import box_room

    grid = box_room()
    traj = [(3.0, 2.0, 0.0), (2.0, 2.0, 0.0), (1.5, 2.2, 0.0)]
    visited = np.zeros(grid.occupancy.shape, bool)
    visited[8, 8:12] = True
    for modes in (None, ["EXPLORING", "SEEKING_DOCK", "DOCKING"]):   # legend beside the map, or over the close-up
        labels = _legend_labels(run_figure(grid, trajectory=traj, collisions=[(2.0, 2.0)], visited=visited,
                                           title="t", modes=modes))
        assert labels[0] == "cells visited", labels
        assert "start" in labels and "dock" in labels and "collision (1)" in labels
        bare = _legend_labels(run_figure(grid, trajectory=traj, collisions=[], visited=None, title="t", modes=modes))
        assert "cells visited" not in bare
