"""Declaring a node's parameters from one table, so every tdec node documents its parameters the same way."""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node


def declare_parameters(node: Node, table: dict[str, tuple[object, str]]) -> dict[str, object]:
    """Declare each ``name: (default, description)`` read-only with its description; return the values."""
    for name, (default, description) in table.items():
        node.declare_parameter(name, default, ParameterDescriptor(description=description, read_only=True))
    return {name: node.get_parameter(name).value for name in table}
