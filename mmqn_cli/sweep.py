"""`mmqn sweep`: memory sizes x seeds, and the paper's Figure 6."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from controller.errors import UserInputError
from controller.validation import check_output_dir, write_atomic
from mmqn_cli.inputs import held_out_maps, read_run, require, train_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--memory", type=int, nargs="+", default=[0, 3, 5, 8, 16], help="memory sizes")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (>= 3 for a band)")
    parser.add_argument("--steps", type=int, default=100_000, help="training steps per run")
    parser.add_argument("--out", type=Path, default=Path("runs/sweep"), help="sweep directory")
    parser.add_argument("--no-turn-commitment", action="store_true",
                        help="train without the turn commitment (is it what removes the trap memory helps in?)")
    parser.add_argument("--place-cells", type=int, default=0,
                        help="a place input of N x N visit cells for every run (0: frames only, the paper's)")
    parser.add_argument("--visit-reward", type=float, default=0.0,
                        help="the reward for ground new to the place memory (needs --place-cells)")
    parser.add_argument("--loop", choices=("sync", "pipelined"), default="sync",
                        help="each run's training loop (docs/training.md, Throughput)")
    parser.add_argument("--coverage-episodes", type=int, default=20,
                        help="each finished run's final network on this many validation maps, behind the shield, "
                             "plotted beside the reward (0: reward only)")
    parser.add_argument("--coverage-steps", type=int, default=1500, help="steps per coverage episode")
    parser.add_argument("--coverage-first-map-seed", type=int, default=10_040,
                        help="the first held-out map of the coverage episodes (default: the validation maps "
                             "10040-10059, neither the evaluation's nor the HIL tests')")
    parser.add_argument("--plot-only", action="store_true",
                        help="only summarise and plot the runs already there (and the coverage measured)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: the runs one after the other here; ray: each run a Ray task, on a local "
                             "Ray of this machine's CPUs or the cluster at --address (the cluster extra)")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="with --backend ray: a running Ray cluster's head (`ray start --head --port=6379`), "
                             "or auto; --out must be on storage every node mounts at the same path")
    parser.add_argument("--no-progress", action="store_true")


def check_runs(base, memories: list[int], seeds: list[int], out: Path) -> None:
    """Every run the sweep would resume, read in full and compared with the sweep's config,
    before any training starts (a damaged checkpoint or another config is one line)."""
    from training.sweep import sweep_trials

    for trial in sweep_trials(base, memories, seeds, out):
        run, wanted = trial.run, trial.config
        if not (run / "checkpoint").exists():
            continue
        saved, _ = read_run(run, "--out")
        if replace(saved, total_steps=wanted.total_steps) != wanted:
            raise UserInputError(f"--out {out}: {run} was trained with another config than this sweep's "
                                 f"(hash {saved.hash[:12]}, this sweep {wanted.hash[:12]}); pick another --out")


def coverage_spec(args: argparse.Namespace):
    """--coverage-*, checked: None with --coverage-episodes 0; the maps must be held-out ones,
    one per episode (training maps are never evaluated)."""
    from training.sweep_coverage import CoverageSpec

    episodes, steps, first = args.coverage_episodes, args.coverage_steps, args.coverage_first_map_seed
    if episodes < 0 or steps < 1:
        raise UserInputError(f"--coverage-episodes {episodes} --coverage-steps {steps}: expected episodes >= 0 "
                             "(0: no coverage) and steps >= 1")
    held_out_maps(first, episodes, "--coverage-first-map-seed")
    return CoverageSpec(episodes, steps, first) if episodes else None


def check_backend(args: argparse.Namespace) -> None:
    """--backend and --address, before any work: the address only with ray, in the form Ray
    takes, and a head answering there. Ray itself (the cluster extra) is required first."""
    if args.address is not None and args.backend != "ray":
        raise UserInputError(f"--address {args.address}: expected only with --backend ray "
                             f"(--backend {args.backend} trains here)")
    if args.backend != "ray" or args.plot_only:
        return
    require("ray")        # the cluster extra: missing, it is one line (mmqn_cli.main)
    if args.address is not None:
        from training.sweep_ray import check_reachable

        check_reachable(args.address)


def main(args: argparse.Namespace) -> int:
    check_backend(args)
    # Plotting the runs already there needs no torch, nor does a driver whose cluster trains.
    if not args.plot_only and not (args.backend == "ray" and args.address is not None):
        require("torch")     # the train extra: missing, it is the first thing said
    from training.sweep import final_table, plot_figure6, run_sweep, summarise

    base = train_config(total_steps=args.steps, turn_commitment=not args.no_turn_commitment,
                        place_cells=args.place_cells, visit_reward=args.visit_reward, loop=args.loop)  # checked here
    for m in args.memory:
        train_config(memory_frames=m)            # and every memory size, before any work
    if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
        raise UserInputError(f"--seeds {args.seeds}: expected distinct seeds >= 0")
    coverage = coverage_spec(args)
    out = check_output_dir(args.out, "--out")
    failed: dict[str, str] = {}   # a Ray sweep's trials that failed, with their errors
    if not args.plot_only:
        check_runs(base, args.memory, args.seeds, out)
        started = time.monotonic()
        if args.backend == "ray":
            from training.sweep_ray import run_sweep_ray

            failed = run_sweep_ray(base, args.memory, args.seeds, out, address=args.address,
                                   progress=not args.no_progress, coverage=coverage).failed
        else:
            run_sweep(base, args.memory, args.seeds, out, progress=not args.no_progress, coverage=coverage)
        print(f"sweep ({args.backend} backend): {len(args.memory) * len(args.seeds)} trials, "
              f"{time.monotonic() - started:.0f} s of wall time in this run (finished ones skipped)")
    summary = summarise(out, args.memory, args.seeds, args.steps, coverage=coverage)
    if not summary["memory"]:
        if failed:
            return failed_trials(failed, len(args.memory) * len(args.seeds))
        raise UserInputError(f"--out {out}: no finished or started runs to plot")
    write_atomic(out / "figure6.json", json.dumps(summary, indent=1) + "\n")   # results: replaced each time
    plot_figure6(summary, out / "figure6.png")
    print("\n".join(final_table(summary)))
    print(f"wrote {out / 'figure6.png'} and {out / 'figure6.json'}")
    return failed_trials(failed, len(args.memory) * len(args.seeds)) if failed else 0


def failed_trials(failed: dict[str, str], total: int) -> int:
    """A Ray sweep's failed trials, one line each, and exit status 1: not every trial finished
    (the figure above is of the runs there). Running the sweep again retries them."""
    print(f"mmqn sweep: {len(failed)} of {total} trials failed (run the sweep again to retry them):", file=sys.stderr)
    for name, line in failed.items():
        print(f"  {name}: {line}", file=sys.stderr)
    return 1
