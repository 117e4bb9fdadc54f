"""ROS 2 simulator nodes that stand in for robot drivers."""
