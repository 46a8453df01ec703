"""Stalled peers: a stopped agent takes the world's timeout path, a stopped trainer holds the world, a killed one not.

The README's stock commands with default parameters; agents and the trainer are suspended with
SIGSTOP (shorter than Fast DDS's 20 s participant lease, so DDS still counts them as alive) or killed.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from rcl_interfaces.msg import Log
from rclpy.qos import QoSProfile, ReliabilityPolicy

from harness import Probe, ended, stock_graph
from tdec_msgs.msg import EpisodeStats, RewardVector, TrainingStats
from tdec_sim.ros.plumbing import STATS_QOS
from tdec_sim.ros.world_node import PARAMETERS

AGENT_STOP = 4.0  # seconds: four lockstep timeouts of the default action_timeout (1 s)
MAX_TRAINER_LAG = PARAMETERS["max_trainer_lag"].default  # the world holds while the trainer is more steps behind
QUIET = 1.0  # seconds without a step after the world said it holds: nothing is in flight any more
LONG_QUIET = 4.0  # seconds without a step that count as a hold the world did not log (its log is rate-limited)
ROSOUT_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)  # every node's log lines
HOLD_CHECK = 3.0  # seconds the held world must stay held (stop in all well below the 20 s lease)


def _steps_when_held(probe: Probe, since: float, timeout: float) -> int:
    """The number of robot 2's rewards once the world is held after the wall time ``since``.

    Silence alone does not show a hold: a world or probe can pause for over a second on a loaded
    machine (CI once saw 1.5 s without a step 6 steps after the trainer stopped, 200 steps short of
    the window). Held means the world said so on /rosout ("holding step ..."), then nothing arrived
    for ``QUIET`` (steps still in flight). The world logs its hold at most every 10 s, so a hold it
    did not log counts once nothing has arrived for ``LONG_QUIET``.
    """
    deadline = time.monotonic() + timeout
    count, since_step = len(probe.rewards), time.monotonic()
    while time.monotonic() < deadline:
        probe.spin_for(0.05)
        if len(probe.rewards) != count:
            count, since_step = len(probe.rewards), time.monotonic()
            continue
        quiet = time.monotonic() - since_step
        said_held = any(log.name == "world" and log.msg.startswith("holding step") and _stamp(log) >= since
                        for log in probe.rosout)
        if (said_held and quiet >= QUIET) or quiet >= LONG_QUIET:
            return count
    raise AssertionError(f"the world still stepped {timeout:.0f}s after the trainer stopped")


def _stamp(log: Log) -> float:
    return log.stamp.sec + log.stamp.nanosec * 1e-9


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    p.episodes = p.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    p.stats = p.collect(TrainingStats, "/trainer/stats", STATS_QOS)
    p.rewards = p.collect(RewardVector, "/robot2/reward")
    p.rosout = p.collect(Log, "/rosout", ROSOUT_QOS)
    yield p
    p.close()


def test_stopped_agent_and_trainer_then_a_killed_trainer(processes, probe):
    nodes = stock_graph(processes)
    probe.spin_until(lambda: len(probe.episodes) >= 2, 90, "two episodes")

    # A stopped agent: the world zero-fills its actions after each timeout and goes on.
    os.kill(nodes["agent2"].pid, signal.SIGSTOP)
    stopped = len(probe.rewards)
    try:
        probe.spin_for(AGENT_STOP)
    finally:
        os.kill(nodes["agent2"].pid, signal.SIGCONT)
    during = probe.rewards[stopped:]
    assert len(during) >= 2, "the world must keep stepping (on timeouts) while an agent is stopped"
    assert sum(r.action_missing for r in during) >= 2, "robot 2 was zero-filled while stopped"
    # After SIGCONT it acts again: a step of robot 2 with its own action. What it sends for the
    # steps it slept through is stale and refused (EpisodeStats.rejected_actions), never taken.
    resumed = len(probe.rewards)
    probe.spin_until(lambda: any(not r.action_missing for r in probe.rewards[resumed:]), 30,
                     "robot 2 to act again after SIGCONT")

    # A stopped trainer holds the world within the flow-control window; continued, it loses nothing.
    # How fast the world reaches the window depends on the machine's load, so wait for the hold.
    os.kill(nodes["trainer"].pid, signal.SIGSTOP)
    try:
        at_stop = len(probe.rewards)
        held = _steps_when_held(probe, since=time.time(), timeout=12.0)
        # The window counts from the trainer's last reported step; allow for the steps in flight.
        assert held - at_stop <= MAX_TRAINER_LAG + 20, "the world ran past the flow-control window"
        probe.spin_for(HOLD_CHECK)
        assert len(probe.rewards) == held, "the world must be held while the trainer is stopped"
    finally:
        os.kill(nodes["trainer"].pid, signal.SIGCONT)
    probe.spin_until(lambda: len(probe.rewards) > held + 50, 30, "the world to go on once the trainer continues")
    steps = sum(e.steps for e in probe.episodes)
    probe.spin_until(lambda: probe.stats and probe.stats[-1].transitions >= steps - 1, 60,
                     "the continued trainer to learn every step")
    assert probe.stats[-1].missing_transitions == 0, "a stopped trainer loses nothing"

    # A killed trainer holds the world only until DDS declares it gone (its 20 s lease); then it runs free.
    processes.stop(nodes["trainer"], signal.SIGKILL)
    before = len(probe.rewards)  # more than the 200 steps of the flow-control window: the world no longer waits
    probe.spin_until(lambda: len(probe.rewards) > before + 300, 60, "the world to run free without its trainer")
    del nodes["trainer"]
    assert not ended(nodes), f"{ended(nodes)} ended"
