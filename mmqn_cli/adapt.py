"""`mmqn adapt`: online learning vs the frozen shipped model in a held-out map with moved boxes."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_dir, check_output_file
from mmqn_cli.inputs import check_model

OUTPUTS = ("adaptation.png", "adaptation.csv", "adaptation.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=None, help="the model to start from (default: the shipped "
                        "models/mmqn.onnx)")
    parser.add_argument("--steps", type=int, default=6000, help="control steps per run (5 Hz)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="held-out map indices (map seed 10000 + index; family rotates)")
    parser.add_argument("--window", type=int, default=500, help="steps per point of the curve")
    parser.add_argument("--boxes", type=int, default=8, help="movable boxes in the map")
    parser.add_argument("--epsilon", type=float, default=0.1,
                        help="exploration of the frozen_eps and online arms (default 0.1, the paper's)")
    parser.add_argument("--out", type=Path, default=Path("runs/adaptation"),
                        help="where the PNG/CSV/JSON go (default runs/adaptation; models/adaptation holds the "
                             "shipped study)")
    parser.add_argument("--force", action="store_true", help="overwrite the PNG/CSV/JSON in --out if they exist")


def main(args: argparse.Namespace) -> int:
    from hil_sim.standin.launch import REPO_MODEL

    model = args.model or REPO_MODEL
    check_model(model, "--model")   # the controller's own check, at its default memory size
    from training.adaptation import AdaptConfig, run_all

    try:
        cfg = AdaptConfig(model=str(model), steps=args.steps, seeds=tuple(args.seeds), window=args.window,
                          movable_boxes=args.boxes, explore_epsilon=args.epsilon)
    except ValueError as error:
        raise UserInputError(str(error)) from None
    check_output_dir(args.out, "--out")
    for name in OUTPUTS:
        check_output_file(args.out / name, "--out", args.force)
    command = "mmqn adapt " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 1 else "mmqn adapt"
    summary = run_all(cfg, args.out, command.strip(), log=lambda text: print(text, flush=True))
    for arm, values in summary["summary"].items():
        print(f"{arm:10s} " + "  ".join(f"{k} {v['mean']:+.4f}" for k, v in values.items() if isinstance(v, dict)))
    print(f"wrote {args.out}/adaptation.png, .csv, .json")
    return 0
