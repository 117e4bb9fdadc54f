"""Robots written as plain rclpy nodes on the common interfaces (no mcem_ros, no mcem_msgs)."""
