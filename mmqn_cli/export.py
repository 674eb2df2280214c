"""`mmqn export`: a training run's Q-network as a checked ONNX model."""

from __future__ import annotations

import argparse
from pathlib import Path

from controller.validation import check_output_file
from mmqn_cli.inputs import read_run, require


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=Path, required=True, help="training run directory (holds checkpoint/)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the .onnx file to write (default RUN/mmqn.onnx; an existing file needs --force)")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file if it exists")


def main(args: argparse.Namespace) -> int:
    require("torch")   # the train extra: missing, it is the first thing said
    read_run(args.run, "--run")   # every checkpoint file read in full, before the export starts
    out = check_output_file(args.out or args.run / "mmqn.onnx", "--out", args.force)
    from training.export import export

    report = export(args.run, out)
    print(f"wrote {report.path} ({report.model_id})")
    print(f"parity torch vs onnxruntime: max abs {report.random_max_abs:.2e} on random states, "
          f"{report.recorded_max_abs:.2e} on recorded states ({report.states_checked} states, "
          f"limit {report.limit:.2g})")
    return 0
