"""ROS-free core of tdec_sim: the scenarios (physics, observations, reward decomposition) and the action rules.

Nothing under ``tdec_sim.core`` imports rclpy or a ROS message; the test suite enforces it.
"""
