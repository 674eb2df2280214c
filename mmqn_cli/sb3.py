"""`mmqn sb3`: train Stable-Baselines3's DQN on the same perception, as an outside reference."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_file
from mmqn_cli.inputs import require, train_config

DEFAULT_OUT = Path("runs/sb3_dqn_m5.zip")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--memory-frames", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the SB3 model file (.zip)")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file if it exists")


def main(args: argparse.Namespace) -> int:
    require("torch", "stable_baselines3")   # the train extra: missing, it is the first thing said
    config = train_config(memory_frames=args.memory_frames, total_steps=args.steps, seed=args.seed)
    if args.out.suffix != ".zip":   # SB3 would save `name` as `name.zip`, and eval --sb3 would miss it
        raise UserInputError(f"--out {args.out}: expected a .zip file path")
    check_output_file(args.out, "--out", args.force, create_parent=args.out == DEFAULT_OUT)   # runs/ may be new
    from training.sb3_baseline import train_sb3_dqn

    t0 = time.perf_counter()
    train_sb3_dqn(config, args.out)
    wall = time.perf_counter() - t0
    print(f"trained SB3 DQN for {args.steps} steps in {wall:.0f} s ({args.steps / wall:.0f} steps/s); "
          f"saved {args.out}")
    print(f"evaluate with: mmqn eval models/mmqn.onnx --sb3 {args.out}")
    return 0
