"""An in-test ROS participant: a node in its own rclpy context that collects and publishes messages."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

from tdec_sim.ros.plumbing import TRAINING_QOS


class Probe:
    """Subscribes topics into lists, publishes, and spins until a condition holds (never sleeps blindly)."""

    def __init__(self, name: str = "probe") -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list] = defaultdict(list)
        self._subs: dict[str, Subscription] = {}

    def collect(self, msg_type: type, topic: str, qos: QoSProfile = TRAINING_QOS,
                on_message: Callable | None = None) -> list:
        """Append every message on ``topic`` to ``self.received[topic]`` (and call ``on_message``)."""
        store = self.received[topic]

        def callback(msg) -> None:
            store.append(msg)
            if on_message is not None:
                on_message(msg)

        self._subs[topic] = self.node.create_subscription(msg_type, topic, callback, qos)
        return store

    def publishers_matched(self, topic: str) -> int:
        """Publishers matched to this probe's subscription of ``topic``: wait on it before they publish."""
        return self._subs[topic].get_publisher_count()

    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:.1f}s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request, ready_timeout: float = 60.0, answer_timeout: float = 30.0,
             resend_after: float | None = None):
        """Call a service of another process once it is ready, and wait for its answer.

        ``resend_after`` (idempotent requests only): send the request again if no answer came in
        that many seconds. Fast DDS can drop the very first response when the server answers
        before it has matched the client's response reader ("failed to send response (timeout)"
        in the server's log); a read-only query may simply be asked again.
        """
        self.spin_until(client.service_is_ready, ready_timeout, f"service {client.srv_name}")
        deadline = time.monotonic() + answer_timeout
        while True:
            future = client.call_async(request)
            wait = answer_timeout if resend_after is None else min(resend_after, deadline - time.monotonic())
            try:
                self.spin_until(future.done, max(wait, 0.0), f"the answer of {client.srv_name}")
                return future.result()
            except AssertionError:
                if resend_after is None or time.monotonic() >= deadline:
                    raise
                client.remove_pending_request(future)

    def spin_for(self, seconds: float) -> None:
        """Keep processing callbacks for a while: only for asserting that something does NOT happen."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def stock_graph(processes, trainer: list[str] | None = None, bag: Path | None = None,
                trainer_params: tuple[str, ...] = ()) -> dict:
    """The README's stock commands with default parameters: world (example YAML), agents `--id 1..3`, trainer.

    ``trainer`` replaces the trainer's command line (a slowed trainer, say); it takes no parameters either.
    ``trainer_params`` (e.g. ``("algo:=mappo_tdec",)``) are the trainer's ``-p`` assignments, as the README
    shows for another learner. With ``bag``, the README's recorder too (`record --ros-args -p output:=<bag>`).
    """
    from ament_index_python.packages import get_package_share_directory

    config = Path(get_package_share_directory("tdec_sim")) / "config" / "navigation.yaml"
    nodes = {"world": processes.ros2_run("tdec_sim", "world", "--ros-args", "--params-file", str(config))}
    for rid in (1, 2, 3):
        nodes[f"agent{rid}"] = processes.ros2_run("tdec_policy", "agent", "--id", str(rid), name=f"agent{rid}")
    params = [arg for assignment in trainer_params for arg in ("-p", assignment)]
    nodes["trainer"] = (processes.ros2_run("tdec_policy", "trainer", *(["--ros-args", *params] if params else []))
                        if trainer is None
                        else processes.start(trainer, name="trainer"))
    if bag is not None:
        nodes["recorder"] = processes.ros2_run("tdec_policy", "record", "--ros-args", "-p", f"output:={bag}",
                                               name="recorder")
    return nodes


def ended(nodes: dict) -> list[str]:
    """The names of ``nodes`` whose process has ended."""
    return [name for name, proc in nodes.items() if proc.poll() is not None]


def last_step_of(rewards: list) -> tuple[int, int]:
    """(episode, step) of the newest RewardVector in ``rewards``, (-1, -1) if none."""
    return (rewards[-1].episode, rewards[-1].step) if rewards else (-1, -1)


def settled_hold(probe: Probe, statuses: list, rewards: list, mark: int, timeout: float, quiet: float = 1.0):
    """The hold the world reports (world/status) after index ``mark`` of ``statuses``, once it stays put for
    ``quiet`` seconds with every reward of its steps in ``rewards`` (one robot's RewardVectors).

    Nothing here is read from a silence alone: the world says when it holds and when it steps again. A
    hold can be released by trainer progress sent before the trainer stopped and still in flight (a
    loaded machine delivers it seconds late): the world then steps on, says so, and holds again; each
    such release must come with a larger trainer count, or the world stepped without cause.
    """
    deadline = time.monotonic() + timeout

    def remaining() -> float:
        return max(deadline - time.monotonic(), 0.0)

    probe.spin_until(lambda: any(s.state == "held" for s in statuses[mark:]), remaining(), "the world to hold")
    while True:
        probe.spin_until(lambda: statuses[-1].state == "held", remaining(), "the world to hold again")
        held, seen = statuses[-1], len(statuses)
        step = (held.last_episode, held.last_step)
        probe.spin_until(lambda s=step: last_step_of(rewards) == s, remaining(), f"the rewards up to {step}")
        count = len(rewards)
        probe.spin_for(quiet)
        if len(statuses) == seen and len(rewards) == count:
            return held
        # It stepped again: the world says why before it steps (its status goes out first).
        probe.spin_until(lambda n=seen: len(statuses) > n, remaining(), "the status of the world that stepped on")
        release = statuses[seen]
        assert release.state == "stepping" and release.trainer_transitions > held.trainer_transitions, \
            f"the world stepped on from its hold at {step} without trainer progress: {release}"
