"""ROS 2 adapters of tdec_sim: the ``world`` node and the plumbing every tdec node shares.

Modules here may import rclpy; they only move the core's inputs and outputs over topics.
"""
