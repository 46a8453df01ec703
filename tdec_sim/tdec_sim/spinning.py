"""How every tdec node spins: rclpy's EventsExecutor in short slices, until shutdown or a stop condition.

The EventsExecutor processes messages several times faster than the single-threaded executor,
but in this rclpy (7.1.x) its ``spin()`` without a timeout busy-loops at 100% CPU and never fires
timers; spinning it in 0.1 s slices avoids both.
"""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node


def spin(node: Node, until: Callable[[], bool] = lambda: False, slice_seconds: float = 0.1) -> None:
    """Process ``node``'s callbacks until ``until()`` is true, Ctrl-C/SIGTERM, or rclpy shutdown."""
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not until():
            executor.spin_once(timeout_sec=slice_seconds)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()


def run_node(node: Node, until: Callable[[], bool] = lambda: False,
             before_exit: Callable[[], None] | None = None) -> None:
    """A node's whole life after construction: spin, then ``before_exit`` (flush, checkpoint), then clean up."""
    try:
        spin(node, until)
        if before_exit is not None:
            before_exit()
    finally:
        node.destroy_node()
        if rclpy.ok(context=node.context):
            rclpy.shutdown(context=node.context)
