"""How every tdec node lives: rclpy's EventsExecutor in short slices, until a stop request or a stop condition.

Two choices, both measured in this rclpy (7.1.x):

- The EventsExecutor processes messages several times faster than the single-threaded executor,
  but its ``spin()`` without a timeout busy-loops at 100% CPU and never fires timers; spinning it
  in 0.1 s slices avoids both, and checks for a stop request every slice.
- rclpy's own signal handlers end in a KeyboardInterrupt raised wherever the interpreter happens to
  be: inside a torch update, a bag write or the shutdown checkpoint itself (CI once lost the
  trainer's final checkpoint that way). :func:`init` installs handlers that only *request* a stop;
  the node then leaves its spin loop between callbacks and runs its ``before_exit`` work in full.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

_stop_requested = threading.Event()


def init(args: list[str] | None = None) -> None:
    """``rclpy.init`` for a node process whose SIGINT/SIGTERM only ask :func:`run_node` to stop."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _stop_requested.clear()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: _stop_requested.set())


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived in a process set up by :func:`init`."""
    return _stop_requested.is_set()


def spin(node: Node, until: Callable[[], bool] = lambda: False, slice_seconds: float = 0.1) -> None:
    """Process ``node``'s callbacks until ``until()`` is true, a stop is requested, or rclpy shuts down."""
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not _stop_requested.is_set() and not until():
            executor.spin_once(timeout_sec=slice_seconds)
    finally:
        executor.shutdown()


def run_node(node: Node, until: Callable[[], bool] = lambda: False,
             before_exit: Callable[[], None] | None = None) -> None:
    """A node's whole life after construction: spin, then ``before_exit`` (flush, checkpoint), then clean up.

    ``before_exit`` also runs when spinning fails, so a bag is closed and a checkpoint written either way.
    """
    try:
        spin(node, until)
    finally:
        try:
            if before_exit is not None:
                before_exit()
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=node.context)
