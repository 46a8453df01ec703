"""ROS-free core of tdec_policy: algorithms, networks, replay, configs, training, evaluation, plots.

Nothing under ``tdec_policy.core`` imports rclpy or a ROS message; the test suite enforces it.
"""
