"""Batch dynamics models of the tasks (pure numpy, no ROS)."""
