"""`mmqn map`: generate a seeded map and write it as a PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from controller.validation import check_output_dir, check_output_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", default="rooms", help="rooms, corridors, dead_ends, cluttered or paper")
    parser.add_argument("--seed", type=int, default=0, help="map seed (0-9999 train, 10000-10099 held out)")
    parser.add_argument("--out", type=Path, default=Path("demo_output"),
                        help="output directory (map_FAMILY_SEED.png there), or a file path ending in .png")


def main(args: argparse.Namespace) -> int:
    # The PNG of a family and seed is the same each time: replaced.
    png_path = args.out.suffix.lower() == ".png"
    out = check_output_file(args.out, "--out", force=True) if png_path else check_output_dir(args.out, "--out")
    from hil_sim.world.map_render import render_map_png
    from hil_sim.world.maps import generate_map, split_of

    grid = generate_map(args.family, args.seed)
    png = out if png_path else out / f"map_{grid.family.value}_{grid.seed}.png"
    render_map_png(grid, png, movable=grid.movable, title=f"{grid.family.value} {grid.seed} ({split_of(grid.seed)})")
    print(f"{png}: {grid.width_m} x {grid.height_m} m, {int(grid.reachable.sum())} reachable cells, "
          f"{len(grid.walls)} boxes")
    return 0
