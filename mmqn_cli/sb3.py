"""`mmqn sb3`: train Stable-Baselines3's DQN on the same perception, as an outside reference."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from controller.errors import UserInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--memory-frames", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/sb3_dqn_m5.zip"), help="the SB3 model file")


def main(args: argparse.Namespace) -> int:
    from training.config import TrainConfig

    config = TrainConfig(memory_frames=args.memory_frames, total_steps=args.steps, seed=args.seed)
    if args.out.is_dir():
        raise UserInputError(f"--out {args.out}: expected a .zip file path, found a directory")
    from training.sb3_baseline import train_sb3_dqn

    t0 = time.perf_counter()
    train_sb3_dqn(config, args.out)
    wall = time.perf_counter() - t0
    print(f"trained SB3 DQN for {args.steps} steps in {wall:.0f} s ({args.steps / wall:.0f} steps/s); "
          f"saved {args.out}")
    print(f"evaluate with: mmqn eval models/mmqn.onnx --sb3 {args.out}")
    return 0
