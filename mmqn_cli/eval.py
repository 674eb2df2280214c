"""`mmqn eval`: coverage, collisions and time stuck on held-out maps, with baselines."""

from __future__ import annotations

import argparse
import json
import zipfile
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_file, write_atomic
from mmqn_cli.inputs import check_model


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("models", type=Path, nargs="*", help="ONNX models to evaluate (baselines always run)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy (one held-out map each)")
    parser.add_argument("--steps", type=int, default=1500, help="steps per episode (coverage after N steps)")
    parser.add_argument("--families", nargs="+", default=None, help="map families (default: all)")
    parser.add_argument("--sb3", type=Path, nargs="*", default=[], help="SB3 DQN models (from mmqn sb3) to add")
    parser.add_argument("--sb3-memory", type=int, default=5, help="the memory size the SB3 models were trained with")
    parser.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file if it exists")


def main(args: argparse.Namespace) -> int:
    if args.episodes < 1 or args.steps < 1:
        raise UserInputError(f"--episodes {args.episodes} --steps {args.steps}: expected integers >= 1")
    for path in args.models:   # the controller's own check, at the model's own memory size
        check_model(path, "model", memory_frames=None)
    for path in args.sb3:   # SB3 saves a zip archive; loading one (torch) takes seconds: the cheap check first
        if not path.is_file() or not zipfile.is_zipfile(path):
            raise UserInputError(f"--sb3 {path}: expected an SB3 model file (a .zip from mmqn sb3), "
                                 f"found {'none' if not path.exists() else 'another kind of file'}")
    if args.out is not None:
        check_output_file(args.out, "--out", args.force)
    from hil_sim.world.env import ALL_FAMILIES
    from training.eval_policies import evaluate, onnx_candidate, random_candidate, reactive_candidate

    families = tuple(args.families or ALL_FAMILIES)
    bad = [f for f in families if f not in ALL_FAMILIES]
    if bad:
        raise UserInputError(f"--families {bad}: expected some of {list(ALL_FAMILIES)}")
    candidates = [random_candidate(0), reactive_candidate()]
    for path in args.models:   # as deployed (turn commitment on), then the bare greedy policy
        candidates += [onnx_candidate(path), onnx_candidate(path, commit_turns=False)]
    if args.sb3:
        from training.sb3_baseline import sb3_candidate

        for path in args.sb3:
            candidates += [sb3_candidate(path, args.sb3_memory), sb3_candidate(path, args.sb3_memory, False)]
    rows = evaluate(candidates, args.episodes, args.steps, families)
    print(f"{'policy':32} {'shield':6} {'coverage':>9} {'seen':>6} {'coll/1000':>9} {'stuck':>6} "
          f"{'reward':>8} {'vetoes':>7}")
    for r in rows:
        print(f"{r['policy']:32} {str(r['shield']):6} {r['coverage']:9.1%} {r['seen']:6.1%} "
              f"{r['collisions_per_1000']:9.2f} {r['stuck_fraction']:6.1%} {r['reward']:8.1f} {r['vetoes']:7.0f}")
    if args.out:
        write_atomic(args.out, json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0
