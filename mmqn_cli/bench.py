"""`mmqn bench`: the benchmark suite; prints a table and writes bench/results/latest.json."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from controller.validation import check_output_file
from mmqn_cli.inputs import require

# What a suite needs beyond the sim extra: the controller suite times torch eager and a filterpy
# Kalman loop as its baselines (make bench installs every extra).
NEEDS = {"training": ("torch",), "controller": ("torch", "filterpy")}
SUITES = {"env": "bench.env_bench", "controller": "bench.controller_bench", "training": "bench.training_bench",
          "learning": "bench.learning_bench", "ros": "bench.ros_bench"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--only", choices=sorted(SUITES), action="append", help="run only these suites")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    parser.add_argument("--out", type=Path, default=Path("bench/results/latest.json"),
                        help="the results JSON (default bench/results/latest.json; replaced each run)")


def main(args: argparse.Namespace) -> int:
    from bench.report import print_table, write_json

    names = args.only or list(SUITES)
    for name in names:   # a missing extra (torch, for the training suite) is the first thing said
        require(*NEEDS.get(name, ()))
    out = check_output_file(args.out, "--out", force=True)   # results, replaced by each run: checked first
    suites = [importlib.import_module(SUITES[name]) for name in names]
    results = []
    for suite in suites:
        results.extend(suite.run(quick=args.quick))
    print_table(results)
    write_json(results, out)
    print(f"\nwrote {out}")
    over = [r.name for r in results if r.within_budget is False]
    if over:
        print("over budget: " + ", ".join(over))
    return 0
