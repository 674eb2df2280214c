"""`mmqn train`: DQN in the pybullet world; every TrainConfig field is a flag."""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

from controller.errors import UserInputError
from mmqn_cli.demo import check_output_dir

_TYPES = {"int": int, "float": float, "str": str}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from training.config import TrainConfig

    defaults = TrainConfig()
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=f"default: {default}")
        elif isinstance(default, tuple):
            item = type(default[0]) if default else str
            parser.add_argument(flag, nargs="+", type=item, default=None,
                                help=f"default: {' '.join(map(str, default))}")
        else:
            parser.add_argument(flag, type=type(default), default=None, help=f"default: {default}")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default runs/m<memory>_s<seed>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _given(args: argparse.Namespace) -> dict:
    from training.config import TrainConfig

    given = {}
    for f in fields(TrainConfig):
        value = getattr(args, f.name)
        if value is not None:
            given[f.name] = tuple(value) if isinstance(value, list) else value
    return given


def main(args: argparse.Namespace) -> int:
    from training.config import TrainConfig

    given = _given(args)
    if args.resume:
        if args.out is None:
            raise UserInputError("--resume: expected --out, the run directory to continue")
        state = args.out / "checkpoint" / "state.json"
        if not state.is_file():
            raise UserInputError(f"--resume: {args.out} holds no checkpoint (expected {state})")
        saved = TrainConfig.from_json(json.loads(state.read_text())["config"])
        clash = {k: (v, getattr(saved, k)) for k, v in given.items()
                 if getattr(saved, k) != v and k != "total_steps"}  # a resume may train longer
        if clash:
            detail = ", ".join(f"{k}: given {a!r}, run has {b!r}" for k, (a, b) in clash.items())
            raise UserInputError(f"--resume {args.out}: flags differ from the run's config ({detail})")
        config = TrainConfig(**{**saved.__dict__, **given})
    else:
        config = TrainConfig(**given)  # validated here, before any work
    out = args.out or Path("runs") / f"m{config.memory_frames}_s{config.seed}"
    if not args.resume and (out / "checkpoint").exists():
        raise UserInputError(f"--out {out}: a run is already there; pass --resume to continue it or pick another")
    check_output_dir(out)
    from training.train import train

    result = train(config, out, resume=args.resume, progress=not args.no_progress)
    if result.interrupted:
        print(f"interrupted at step {result.steps}; checkpoint saved in {out}/checkpoint")
        print(f"resume with: mmqn train --out {out} --resume")
        return 130
    done = result.steps - result.started_at
    print(f"trained {done} steps in {result.seconds:.0f} s ({result.rate:.0f} steps/s), "
          f"{result.steps} in all; run in {out}")
    print(f"export with: mmqn export --run {out} --out models/mmqn.onnx")
    return 0
