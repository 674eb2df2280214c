"""`mmqn export`: a training run's Q-network as a checked ONNX model."""

from __future__ import annotations

import argparse
from pathlib import Path

from controller.errors import UserInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=Path, required=True, help="training run directory (holds checkpoint/)")
    parser.add_argument("--out", type=Path, default=Path("models/mmqn.onnx"), help="the .onnx file to write")


def main(args: argparse.Namespace) -> int:
    if not (args.run / "checkpoint").is_dir():
        raise UserInputError(f"--run {args.run}: expected a training run directory with a checkpoint/")
    from training.export import export

    report = export(args.run, args.out)
    print(f"wrote {report.path} ({report.model_id})")
    print(f"parity torch vs onnxruntime: max abs {report.random_max_abs:.2e} on random states, "
          f"{report.recorded_max_abs:.2e} on recorded states ({report.states_checked} states, limit 1e-5)")
    return 0
