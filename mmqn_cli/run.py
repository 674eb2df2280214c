"""`mmqn run`: the ROS 2 controller node, the shipped model by default.

Every node parameter has a flag (--control-rate-hz for control_rate_hz, --model for
model_path); a flag given wins over the same parameter set after --ros-args, and
everything after --ros-args goes to rclpy untouched (remaps, a namespace, -p, logging).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from typing import Any

from controller.errors import UserInputError
from controller.ros.parameters import PARAMS


def _flag(name: str) -> str:
    return "--model" if name == "model_path" else "--" + name.replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for spec in PARAMS:
        if spec.kind is bool:
            parser.add_argument(_flag(spec.name), dest=spec.name, action=argparse.BooleanOptionalAction,
                                default=None, help=spec.description)
        else:
            parser.add_argument(_flag(spec.name), dest=spec.name, type=spec.kind, default=None,
                                help=f"{spec.description} (default {spec.default})")
    parser.add_argument("--use-sim-time", action="store_true", default=None,
                        help="run on /clock's time (a simulator's); same as -p use_sim_time:=true")
    parser.add_argument("--seed", type=int, default=None, help="seed of the epsilon-greedy draws (default: random)")
    parser.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[],
                        help="the rest goes to rclpy as ROS arguments (-r, -p, --log-level, ...)")


def overrides(args: argparse.Namespace) -> list[Any]:
    from rclpy.parameter import Parameter

    names = [spec.name for spec in PARAMS] + ["use_sim_time"]
    return [Parameter(name, value=getattr(args, name)) for name in names if getattr(args, name) is not None]


def main(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from controller.ros.node import ControllerNode

    logging.basicConfig(level=logging.INFO, format="[mmqn run] %(levelname)s %(message)s", stream=sys.stderr)
    try:
        rclpy.init(args=["mmqn", "--ros-args", *args.ros_args] if args.ros_args else ["mmqn"])
    except Exception as error:  # noqa: BLE001 - rcl's argument errors are RCLError, not ValueError
        raise UserInputError(f"--ros-args {' '.join(args.ros_args)}: rclpy refused them ({error})") from None
    # Ours, not rclpy's: its handlers shut the context down at once, before the zero twist can go
    # out. Plain signal.signal works on Humble and Jazzy alike; spin_once's timeout lets the
    # flag be seen within 0.1 s.
    stopping: list[int] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, _frame: stopping.append(number))
    node = None
    try:
        node = ControllerNode(parameter_overrides=overrides(args), seed=args.seed)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stopping and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if rclpy.ok():          # else someone shut the context down: nothing can be published
            node.stop()
        if stopping:
            node.get_logger().info(f"{signal.Signals(stopping[0]).name}: stopped with a zero twist")
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
