"""`mmqn demo`: one seeded episode in a held-out map with the reactive baseline."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from controller.errors import UserInputError

DEFAULT_OUT = Path("demo_output")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", default="rooms", help="map family (rooms, corridors, dead_ends, cluttered, paper)")
    parser.add_argument("--map-seed", type=int, default=10_000, help="map seed; 10000-10099 are held out from training")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (start pose, sensor noise)")
    parser.add_argument("--steps", type=int, default=1500, help="control steps (0.2 s each)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory for the PNG")


def check_output_dir(path: Path) -> Path:
    """Create the directory or say why not, before any work starts."""
    if path.exists() and not path.is_dir():
        raise UserInputError(f"--out {path}: expected a directory, found a file")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserInputError(f"--out {path}: cannot create the directory ({err.strerror})") from None
    probe = path / ".write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserInputError(f"--out {path}: directory is not writable ({err.strerror})") from None
    return path


def main(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise UserInputError(f"--steps {args.steps}: expected an integer >= 1")
    out = check_output_dir(args.out)
    from controller.reactive import ReactivePolicy
    from hil_sim.env import EnvConfig, ExplorationEnv
    from hil_sim.maps import render_map_png, split_of

    config = EnvConfig(families=(args.family,), map_seeds=range(args.map_seed, args.map_seed + 1),
                       max_episode_steps=args.steps)
    env = ExplorationEnv(config)
    policy = ReactivePolicy()
    try:
        obs, info = env.reset(seed=args.seed)
        total_reward, contact_steps = 0.0, 0
        t0 = time.perf_counter()
        done = False
        while not done:
            ranges = env.perceive(obs).ranges
            obs, r, terminated, truncated, info = env.step(policy.act(ranges))
            total_reward += r
            contact_steps += int(info["in_contact"])
            done = terminated or truncated
        wall = time.perf_counter() - t0
        steps = info["steps"]
        png = out / "demo.png"
        title = (f"{args.family} map {args.map_seed} ({split_of(args.map_seed)}), reactive baseline, "
                 f"{steps} steps: coverage {info['coverage']:.0%}, collisions {info['collisions']}")
        render_map_png(env.grid, png, trajectory=env.trajectory, visited=env.coverage.visited,
                       seen=env.coverage.seen, movable=env.world.movable, title=title)
    finally:
        env.close()
    print(f"map            {args.family} seed {args.map_seed} ({split_of(args.map_seed)})")
    print("policy         reactive baseline (turn away from the nearer side, else forward)")
    print(f"steps          {steps} ({steps * config.world.control_period_s:.0f} s simulated)")
    print(f"coverage       {info['coverage']:.1%} of reachable cells visited, {info['seen']:.1%} seen by the camera")
    print(f"collisions     {info['collisions']} distinct contacts, {contact_steps} steps in contact")
    print(f"reward         {total_reward:.1f}")
    print(f"speed          {steps / wall:.0f} steps/s (render + physics + perception + policy)")
    print(f"map PNG        {png}")
    return 0
