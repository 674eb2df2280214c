"""`mmqn eval`: coverage, collisions and time stuck on held-out maps, with baselines: random,
the hand rules, the sim-only frontier ceiling (training/eval_policies.py)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import zipfile
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_file, write_atomic
from mmqn_cli.inputs import check_model, held_out_maps


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("models", type=Path, nargs="*", help="ONNX models to evaluate (baselines always run)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy (one held-out map each)")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per episode (coverage after N steps; default 1500, 3600 with --long-run); "
                             "coverage at 300 s and 900 s where the run is that long (1500, 4500 steps)")
    parser.add_argument("--families", nargs="+", default=None, help="map families (default: all)")
    parser.add_argument("--sb3", type=Path, nargs="*", default=[], help="SB3 DQN models (from mmqn sb3) to add")
    parser.add_argument("--sb3-memory", type=int, default=5, help="the memory size the SB3 models were trained with")
    parser.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    parser.add_argument("--force", action="store_true", help="overwrite the --out file if it exists")
    parser.add_argument("--long-run", action="store_true",
                        help="instead: the controller itself (shield, contact memory, back-off) left alone on "
                             "--maps-per-family maps of each family for --steps steps each (default 3600): "
                             "contacts per 1,000 steps, repeats at one place, the worst map")
    parser.add_argument("--maps-per-family", type=int, default=4, help="with --long-run: held-out maps per family")
    parser.add_argument("--first-map-seed", type=int, default=None,
                        help="the first held-out map seed (default 10000, the evaluation's); choose models on "
                             "others, e.g. 10040 (validation maps: neither the evaluation's nor the tests')")
    parser.add_argument("--map-start", action="store_true",
                        help="start each episode at its map's own start (where the HIL stand-in starts the robot) "
                             "instead of a random free pose: with --families rooms --steps 900, the HIL "
                             "exploration test's case (left the start room within 180 s)")
    parser.add_argument("--as-driven", action="store_true",
                        help="only each policy as the controller drives it: behind the shield, models with the "
                             "turn commitment (a quarter of the runs; for choosing models)")
    parser.add_argument("--no-baselines", action="store_true",
                        help="only the models given (no random, hand rules or ceiling: no ratios)")


def main(args: argparse.Namespace) -> int:
    if args.long_run:
        return long_run_main(args)
    args.steps = 1500 if args.steps is None else args.steps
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
    map_seeds = _map_seeds(args.first_map_seed, args.episodes)
    if args.no_baselines and not (args.models or args.sb3):
        raise UserInputError("--no-baselines with no model: expected ONNX models or --sb3 models to evaluate")
    from training.eval_policies import baseline_candidates, evaluate, onnx_candidate

    families = _families(args.families)
    candidates = [] if args.no_baselines else baseline_candidates()
    commitments = (True,) if args.as_driven else (True, False)
    for path in args.models:   # as deployed (turn commitment on), then the bare greedy policy
        candidates += [onnx_candidate(path, commit_turns=c) for c in commitments]
    if args.sb3:
        from training.sb3_baseline import sb3_candidate

        for path in args.sb3:
            candidates += [sb3_candidate(path, args.sb3_memory, c) for c in commitments]
    if args.as_driven:   # and behind the shield only
        candidates = [dataclasses.replace(c, shield_modes=(True,)) for c in candidates]
    rows = evaluate(candidates, args.episodes, args.steps, families, map_seeds=map_seeds, map_start=args.map_start)
    print_table(rows)
    if args.out:
        write_atomic(args.out, json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


def _cell(value: float | None, spec: str, width: int) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}{spec}}"


def print_table(rows: list[dict]) -> None:
    """One line a policy and shield setting. cov@300s / cov@900s: '-' where the runs were shorter;
    left: share of the runs on maps of more than one room that left the start room, in (s) the
    mean time they took ('-' where none did or no map had two rooms); /hand, /ceil: coverage over
    the best hand rule's and the frontier ceiling's, both behind the shield."""
    print(f"{'policy':34} {'shield':6} {'coverage':>9} {'seen':>6} {'coll/1000':>9} {'stuck':>6} "
          f"{'reward':>8} {'vetoes':>7} {'cov@300s':>8} {'cov@900s':>8} {'left':>5} {'in (s)':>6} {'rooms':>5} "
          f"{'/hand':>5} {'/ceil':>5}")
    for r in rows:
        print(f"{r['policy']:34} {str(r['shield']):6} {r['coverage']:9.1%} {r['seen']:6.1%} "
              f"{r['collisions_per_1000']:9.2f} {r['stuck_fraction']:6.1%} {r['reward']:8.1f} {r['vetoes']:7.0f} "
              f"{_cell(r['coverage_300s'], '.1%', 8)} {_cell(r['coverage_900s'], '.1%', 8)} "
              f"{_cell(r['left_start_room'], '.0%', 5)} {_cell(r['left_start_room_s'], '.0f', 6)} "
              f"{r['rooms_visited']:5.1f} {_cell(r['coverage_vs_best_hand_rule'], '.2f', 5)} "
              f"{_cell(r['coverage_vs_ceiling'], '.2f', 5)}")
    multi = max((r["multi_room_episodes"] for r in rows), default=0)
    print(f"coverage: footprint share of the reachable floor at the end; contacts (coll/1000) per 1,000 steps; "
          f"{multi} of {rows[0]['episodes'] if rows else 0} maps have more than one room. The frontier ceiling "
          f"is sim-only: it plans with the true pose")


def _map_seeds(first: int | None, episodes: int) -> range:
    """The held-out seeds from --first-map-seed, one per episode; never a training map's."""
    from hil_sim.world.maps import HELDOUT_SEEDS

    return HELDOUT_SEEDS if first is None else held_out_maps(first, episodes, "--first-map-seed")


def _families(given: list[str] | None) -> tuple[str, ...]:
    """--families, checked (default: all)."""
    from hil_sim.world.env import ALL_FAMILIES

    families = tuple(given or ALL_FAMILIES)
    bad = [f for f in families if f not in ALL_FAMILIES]
    if bad:
        raise UserInputError(f"--families {bad}: expected some of {list(ALL_FAMILIES)}")
    return families


def long_run_main(args: argparse.Namespace) -> int:
    """`mmqn eval --long-run MODEL`: training/long_run.py on each family's first held-out maps."""
    if args.map_start:
        raise UserInputError("--map-start with --long-run: expected one or the other (the long run starts from a "
                             "seeded random pose on each map)")
    if len(args.models) != 1 or args.sb3:
        raise UserInputError(f"--long-run with models {[str(m) for m in args.models]}"
                             f"{' and --sb3' if args.sb3 else ''}: expected exactly one ONNX model")
    steps = 3600 if args.steps is None else args.steps
    if steps < 1 or args.maps_per_family < 1:
        raise UserInputError(f"--steps {steps} --maps-per-family {args.maps_per_family}: expected integers >= 1")
    families = _families(args.families)
    model = args.models[0]
    check_model(model, "model")          # the controller's own check, at its default contract: what it drives
    if args.out is not None:
        check_output_file(args.out, "--out", args.force)
    from training.long_run import LongRunConfig, long_run, summary

    cfg = LongRunConfig(steps=steps, maps_per_family=args.maps_per_family, families=families)
    runs = long_run(model, cfg)
    rows = [r.row(cfg) for r in runs]
    print(f"{'family':10} {'map':>6} {'coverage':>9} {'contacts':>8} {'per 1000':>8} {'repeats':>7} {'vetoes':>7}")
    for r in rows:
        print(f"{r['family']:10} {r['map_seed']:6d} {r['coverage']:9.1%} {r['contacts']:8d} "
              f"{r['contacts_per_1000']:8.2f} {r['repeats_within_window']:7d} {r['vetoes']:7d}")
    total = summary(runs, cfg)
    worst = total["worst"]
    print(f"all {total['maps']} maps, {total['steps']} steps: {total['contacts']} contacts, "
          f"{total['contacts_per_1000']:.3f} per 1,000 steps, {total['repeats_within_window']} at the place of "
          f"another within {cfg.repeat_window_s:.0f} s ({cfg.same_place_m} m), coverage {total['coverage']:.1%}; "
          f"worst map {worst['family']} {worst['map_seed']} ({worst['contacts_per_1000']:.2f} per 1,000 steps, "
          f"{worst['repeats_within_window']} repeats)")
    if args.out:
        config = {"steps": steps, "maps_per_family": args.maps_per_family, "families": list(families),
                  "same_place_m": cfg.same_place_m, "repeat_window_s": cfg.repeat_window_s}
        write_atomic(args.out, json.dumps({"config": config, "summary": total, "maps": rows}, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0
