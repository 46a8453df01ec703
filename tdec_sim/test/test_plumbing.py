"""A node's SIGINT/SIGTERM only request a stop: the running callback and the shutdown work both finish."""

from __future__ import annotations

import re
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


class _FailingPublisher:
    topic_name = "/robot1/observation"

    def publish(self, _msg) -> None:
        from rclpy._rclpy_pybind11 import RCLError

        raise RCLError("Failed to publish: cannot publish data")


def test_a_failed_publish_is_counted_per_topic_and_never_raises(ros_domain: int):
    from tdec_sim.ros.plumbing import PublishGuard, RateLimitedLog

    context = Context()
    rclpy.init(context=context)
    node = Node("guarded", context=context)
    try:
        guard = PublishGuard(RateLimitedLog(node))
        assert [guard.publish(_FailingPublisher(), object()) for _ in range(3)] == [False] * 3
        assert guard.fields() == (["/robot1/observation"], [3])
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_parameter_tables_check_types_and_values_and_take_an_integer_for_a_float(ros_domain: int):
    from tdec_sim.ros.plumbing import OneOf, Param, ParameterError, Range, declare_parameters

    table = {"rate": Param(10.0, "steps per second", Range(0, above=True), runtime=True),
             "mode": Param("lockstep", "mode", OneOf(("lockstep", "realtime"))),
             "robots": Param(3, "robots", Range(1, 64))}
    cases = [(["rate:=20"], {"rate": 20.0, "mode": "lockstep", "robots": 3}),
             (["robots:=abc"], "parameter robots:='abc' is not allowed (expects an integer)"),
             (["mode:=bogus"], "parameter mode:='bogus' is not allowed (allowed: one of lockstep, realtime)"),
             (["rate:=0.0"], "parameter rate:=0.0 is not allowed (allowed: > 0)")]
    for assignments, expected in cases:
        context = Context()
        rclpy.init(context=context, args=["x", "--ros-args", *[a for s in assignments for a in ("-p", s)]])
        node = Node("table", context=context)
        try:
            if isinstance(expected, dict):
                assert declare_parameters(node, table) == expected
                assert node.describe_parameter("mode").read_only and not node.describe_parameter("rate").read_only
            else:
                with pytest.raises(ParameterError, match=re.escape(expected)):
                    declare_parameters(node, table)
        finally:
            node.destroy_node()
            rclpy.shutdown(context=context)
