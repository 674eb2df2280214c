"""A bare echo node: a Twist on `cmd_vel` for every Image on `depth/image_raw`, nothing else.

The ROS benchmark's baseline (bench/ros_bench.py): the DDS round trip and rclpy's own cost,
measured beside the real controller node in the same run. `python -m hil_sim.standin.echo_node`.
"""

from __future__ import annotations

import rclpy
from geometry_msgs.msg import Twist
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("bench_echo")
    pub = node.create_publisher(Twist, "cmd_vel", 10)
    node.create_subscription(Image, "depth/image_raw", lambda _msg: pub.publish(Twist()), qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
