"""main() of the plain-rclpy robots: init with the ROS arguments, spin the node until Ctrl-C or
SIGTERM, shut down (rclpy alone, like the robots)."""
from __future__ import annotations

import sys
from typing import Callable, List

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def spin(make_node: Callable[[], Node], ros_args: List[str]) -> int:
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = make_node()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
