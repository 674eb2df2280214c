"""A node of one's own in a private domain, in its own rclpy Context: how the tests and the
ROS benchmark talk to the real nodes they start (launch.py), without sharing rclpy's
global state."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data

from hil_sim.standin.launch import ros_environment

SENSOR_QOS = qos_profile_sensor_data   # what the robot's drivers publish with (best effort, keep last 5)


class RosSide:
    """A node of the caller's own (a test, a benchmark), in its own Context: no shared rclpy global state."""

    def __init__(self, domain_id: int, name: str = "test_side") -> None:
        os.environ.update(ros_environment(domain_id))   # rcl reads the discovery settings once, at init
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.02, end - time.monotonic())))

    def spin_until(self, done: Callable[[], bool], timeout: float, every: Callable[[], Any] | None = None,
                   period: float = 0.1) -> bool:
        """Spin until done() or timeout; call every() each `period` (publishing sensors, say)."""
        end = time.monotonic() + timeout
        next_call = 0.0
        while time.monotonic() < end:
            if every is not None and time.monotonic() >= next_call:
                every()
                next_call = time.monotonic() + period
            if done():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return done()

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 5.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name}: not available after {timeout} s")
            future = client.call_async(request)
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)
            if not future.done():
                raise TimeoutError(f"service {name}: no answer after {timeout} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def ros_side(domain_id: int, name: str = "test_side") -> Iterator[RosSide]:
    side = RosSide(domain_id, name)
    try:
        yield side
    finally:
        side.close()


