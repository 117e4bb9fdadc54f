"""ROS 2 nodes: thin rclpy wrappers around the pure :mod:`mcem_ros` objects."""
