"""A node's SIGINT/SIGTERM only request a stop: the running callback and the shutdown work both finish."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from tdec_sim.ros.plumbing import run_node

# A node whose timer callback signals its own process and keeps working; `before_exit` then works too.
# Under rclpy's own handlers the KeyboardInterrupt lands inside that callback (or inside before_exit),
# where it would cut short, for example, the checkpoint a trainer writes when stopped.
_NODE = textwrap.dedent("""
    import os, signal, sys, time
    from rclpy.node import Node
    from tdec_sim.ros.plumbing import init, run_node

    init()
    node = Node("signalled")

    def busy(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sum(range(1000))

    def on_timer():
        timer.cancel()
        os.kill(os.getpid(), signal.{sig})
        busy(0.3)
        print("callback finished", flush=True)

    def before_exit():
        busy(0.3)
        os.kill(os.getpid(), signal.{sig})  # a second signal while the shutdown work runs
        busy(0.3)
        print("before_exit finished", flush=True)

    timer = node.create_timer(0.05, on_timer)
    run_node(node, before_exit=before_exit)
    print("exited cleanly", flush=True)
""")


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_lets_the_running_callback_and_the_shutdown_work_finish(ros_domain: int, sig: str):
    result = subprocess.run([sys.executable, "-c", _NODE.format(sig=sig)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["callback finished", "before_exit finished",
                                          "exited cleanly"], result.stderr
    assert "KeyboardInterrupt" not in result.stderr


def test_the_shutdown_work_runs_even_when_spinning_fails(ros_domain: int):
    context = Context()
    rclpy.init(context=context)
    node = Node("failing", context=context)
    finished: list[str] = []

    def broken_stop_condition() -> bool:
        raise RuntimeError("spinning failed")

    with pytest.raises(RuntimeError, match="spinning failed"):
        run_node(node, until=broken_stop_condition, before_exit=lambda: finished.append("bag closed"))
    assert finished == ["bag closed"]
    assert not context.ok(), "rclpy is shut down after the node's life"
