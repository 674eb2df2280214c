"""`mmqn eval`: coverage, collisions and time stuck on held-out maps, with baselines."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.errors import UserInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("models", type=Path, nargs="*", help="ONNX models to evaluate (baselines always run)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy (one held-out map each)")
    parser.add_argument("--steps", type=int, default=1500, help="steps per episode (coverage after N steps)")
    parser.add_argument("--families", nargs="+", default=None, help="map families (default: all)")
    parser.add_argument("--sb3", type=Path, nargs="*", default=[], help="SB3 DQN models (from mmqn sb3) to add")
    parser.add_argument("--sb3-memory", type=int, default=5, help="the memory size the SB3 models were trained with")
    parser.add_argument("--out", type=Path, default=None, help="write the table as JSON here")


def main(args: argparse.Namespace) -> int:
    if args.episodes < 1 or args.steps < 1:
        raise UserInputError(f"--episodes {args.episodes} --steps {args.steps}: expected integers >= 1")
    for path in [*args.models, *args.sb3]:
        if not path.is_file():
            raise UserInputError(f"{path}: expected a model file")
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
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0
