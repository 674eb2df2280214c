"""`mmqn <command>`: a thin dispatcher; each command's module is imported only when run,
so `mmqn run` on the robot never loads torch or pybullet."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from controller.errors import UserInputError
from mmqn_cli import _interrupted_starting

# name -> (module, one-line help). The module has `add_arguments(parser)` and `main(args) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mmqn_cli.demo",
             "the controller node and the HIL stand-in over ROS 2 in a held-out map: a summary and a PNG"),
    "map": ("mmqn_cli.map", "generate a seeded map and write it as a PNG"),
    "train": ("mmqn_cli.train", "train the Q-network with DQN in the pybullet world (resumable)"),
    "sb3": ("mmqn_cli.sb3", "train Stable-Baselines3 DQN on the same perception (an outside reference)"),
    "eval": ("mmqn_cli.eval", "evaluate ONNX models against random and reactive baselines on held-out maps"),
    "sweep": ("mmqn_cli.sweep", "memory sizes x seeds: train each and draw the paper's Figure 6"),
    "export": ("mmqn_cli.export", "export a training run's Q-network to ONNX with its metadata and parity check"),
    "run": ("mmqn_cli.run", "run the ROS 2 controller node (the shipped model by default); --ros-args pass through"),
    "hil": ("mmqn_cli.hil", "run the pybullet HIL stand-in node that speaks the robot's ROS 2 topics"),
    "dock-trials": ("mmqn_cli.dock_trials", "seeded HIL docking attempts from random starts in view of the dock"),
    "adapt": ("mmqn_cli.adapt",
              "online learning vs the frozen model in a held-out map with moved boxes (Figures 9-10)"),
    "bench": ("mmqn_cli.bench", "run the benchmark suite, print a table, write bench/results/latest.json"),
}


# The optional extras (pyproject.toml's [project.optional-dependencies]) by the top-level module
# each one installs: a command whose imports reach a missing one says which extra it needs and
# how to install it, in one line, instead of a ModuleNotFoundError traceback (`make demo` installs
# only sim and ros; `make venv` installs every extra). tests/test_cli_bad_input.py checks this
# table against pyproject.toml.
EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "train", "stable_baselines3": "train", "tensorboard": "train", "tqdm": "sim",
    "pybullet": "sim", "scipy": "sim", "gymnasium": "sim", "matplotlib": "sim", "mcap": "sim", "mcap_ros2": "sim",
    "rclpy": "ros", "sensor_msgs": "ros", "geometry_msgs": "ros", "std_msgs": "ros", "nav_msgs": "ros",
    "diagnostic_msgs": "ros", "std_srvs": "ros", "filterpy": "dev", "ray": "cluster",
}
# Commands that need the train extra (torch or Stable-Baselines3): the README's table says so.
NEEDS_TRAIN = ("train", "sb3", "sweep", "export", "bench")


def missing_extra(error: ModuleNotFoundError) -> str | None:
    """The one-line answer for a missing optional dependency, or None if `error` is not one."""
    module = (error.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(module)
    if extra is None:
        return None
    where = "; on a Jetson rclpy comes from ROS 2's apt repository, docs/jetson.md" if extra == "ros" else ""
    return (f"needs the {extra} extra ({module} is not installed): run `make venv`, which installs every extra "
            f"(or pip install -e '.[{extra}]'{where})")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mmqn", description="MMQN: memory-based multilayer Q-network robot explorer.")
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints help or the "invalid choice" error and exits
        return 2
    name = argv[0]
    try:   # the command's imports may reach a missing extra, and a Ctrl-C while they load (1 s and more
           # for `mmqn run`) is one line too
        module = importlib.import_module(COMMANDS[name][0])
        sub = argparse.ArgumentParser(prog=f"mmqn {name}", description=COMMANDS[name][1])
        module.add_arguments(sub)
        args = sub.parse_args(argv[1:])
        # Until here a Ctrl-C ends in one line at once (mmqn_cli/__init__.py): a KeyboardInterrupt
        # raised inside a C extension's import (numpy, onnxruntime) can come out as an ImportError.
        if signal.getsignal(signal.SIGINT) is _interrupted_starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        return int(module.main(args) or 0)
    except ModuleNotFoundError as err:
        message = missing_extra(err)
        if message is None:
            raise
        print(f"mmqn {name}: error: {message}", file=sys.stderr)
        return 2
    except UserInputError as err:
        print(f"mmqn {name}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.filename is None:
            raise
        print(f"mmqn {name}: error: {err.filename}: {err.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mmqn {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
