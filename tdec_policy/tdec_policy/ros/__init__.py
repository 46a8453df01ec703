"""ROS 2 adapters of tdec_policy: the agent, trainer, recorder and monitor nodes, and ``tdec graph``.

Modules here may import rclpy; the learning itself is ``tdec_policy.core``.
"""
