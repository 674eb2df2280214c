"""`mmqn sweep`: memory sizes x seeds, and the paper's Figure 6."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.errors import UserInputError
from mmqn_cli.demo import check_output_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--memory", type=int, nargs="+", default=[0, 3, 5, 8, 16], help="memory sizes")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (>= 3 for a band)")
    parser.add_argument("--steps", type=int, default=100_000, help="training steps per run")
    parser.add_argument("--out", type=Path, default=Path("runs/sweep"), help="sweep directory")
    parser.add_argument("--plot-only", action="store_true", help="only summarise and plot the runs already there")
    parser.add_argument("--no-progress", action="store_true")


def main(args: argparse.Namespace) -> int:
    from training.config import TrainConfig
    from training.sweep import final_table, plot_figure6, run_sweep, summarise

    base = TrainConfig(total_steps=args.steps)  # validates the step count
    for m in args.memory:
        TrainConfig(memory_frames=m)            # and every memory size, before any work
    if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
        raise UserInputError(f"--seeds {args.seeds}: expected distinct seeds >= 0")
    out = check_output_dir(args.out)
    if not args.plot_only:
        run_sweep(base, args.memory, args.seeds, out, progress=not args.no_progress)
    summary = summarise(out, args.memory, args.seeds, args.steps)
    if not summary["memory"]:
        raise UserInputError(f"--out {out}: no finished or started runs to plot")
    (out / "figure6.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot_figure6(summary, out / "figure6.png")
    print("\n".join(final_table(summary)))
    print(f"wrote {out / 'figure6.png'} and {out / 'figure6.json'}")
    return 0
