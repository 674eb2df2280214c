"""`mmqn train`: DQN in the pybullet world; every TrainConfig field is a flag."""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_dir
from mmqn_cli.inputs import read_run, require, train_config

_TYPES = {"int": int, "float": float, "str": str}
FLAG_NAMES = {"total_steps": "steps"}   # one name for one thing: --steps, as in sweep, sb3, eval and adapt


def flag_of(field: str) -> str:
    return "--" + FLAG_NAMES.get(field, field).replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from training.config import LoopMode, TrainConfig

    choices = {"loop": [m.value for m in LoopMode]}
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        flag = flag_of(f.name)
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                                help=f"default: {default}")
        elif isinstance(default, tuple):
            item = type(default[0]) if default else str
            parser.add_argument(flag, dest=f.name, nargs="+", type=item, default=None,
                                help=f"default: {' '.join(map(str, default))}")
        else:
            parser.add_argument(flag, dest=f.name, type=type(default), default=None, choices=choices.get(f.name),
                                help=f"default: {default}")
    parser.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu",
                        help="where the learner's networks live: cuda needs a CUDA build of torch and a GPU "
                             "(without them it says so and trains on the CPU); auto takes one if there is one")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default runs/m<memory>_s<seed>)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint (--steps: the new total, above the "
                             "run's step)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _given(args: argparse.Namespace) -> dict:
    from training.config import TrainConfig

    given = {}
    for f in fields(TrainConfig):
        value = getattr(args, f.name)
        if value is not None:
            given[f.name] = tuple(value) if isinstance(value, list) else value
    return given


def _resumed_config(args: argparse.Namespace, given: dict):
    if args.out is None:
        raise UserInputError("--resume: expected --out, the run directory to continue")
    if not (args.out / "checkpoint").is_dir():
        raise UserInputError(f"--resume: {args.out} holds no checkpoint (expected {args.out / 'checkpoint'})")
    saved, state = read_run(args.out, "--resume")   # every checkpoint file read in full, before any work
    clash = {k: (v, getattr(saved, k)) for k, v in given.items()
             if getattr(saved, k) != v and k != "total_steps"}  # a resume may train longer
    if clash:
        detail = ", ".join(f"{flag_of(k)}: given {a!r}, run has {b!r}" for k, (a, b) in clash.items())
        raise UserInputError(f"--resume {args.out}: flags differ from the run's config ({detail})")
    config = train_config(**{**saved.__dict__, **given})
    if config.total_steps <= state["step"]:
        asked = f"--steps {config.total_steps}" if "total_steps" in given else f"its --steps ({config.total_steps})"
        raise UserInputError(f"--resume {args.out}: the run is at step {state['step']} already, {asked} trains "
                             f"nothing; pass --steps above {state['step']} to train longer")
    return config


def main(args: argparse.Namespace) -> int:
    require("torch")   # the train extra: missing, it is the first thing said
    given = _given(args)
    config = _resumed_config(args, given) if args.resume else train_config(**given)  # checked before any work
    out = args.out or Path("runs") / f"m{config.memory_frames}_s{config.seed}"
    if not args.resume and (out / "checkpoint").exists():
        raise UserInputError(f"--out {out}: a run is already there; pass --resume to continue it or pick another")
    check_output_dir(out, "--out")
    from training.device import DeviceChoice, resolve
    from training.train import train

    device = resolve(DeviceChoice(args.device))
    if device.note:
        print(device.note)
    result = train(config, out, resume=args.resume, progress=not args.no_progress, device=device)
    if result.interrupted:
        print(f"interrupted at step {result.steps}; checkpoint saved in {out}/checkpoint")
        print(f"resume with: mmqn train --out {out} --resume")
        return 130
    done = result.steps - result.started_at
    print(f"trained {done} steps in {result.seconds:.0f} s ({result.rate:.0f} steps/s, {config.loop} loop, "
          f"{device.name}), {result.steps} in all; run in {out}")
    print(f"export with: mmqn export --run {out} (writes {out / 'mmqn.onnx'})")
    return 0
