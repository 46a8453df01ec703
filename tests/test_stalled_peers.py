"""Stalled peers on one stock graph: a paused world blames no agent, a stopped agent takes the world's timeout
path, a stopped trainer holds the world, a killed one not.

The README's stock commands with default parameters; the world, an agent and the trainer are suspended
with SIGSTOP (shorter than Fast DDS's 20 s participant lease, so DDS still counts them as alive) or
killed. What each phase concludes comes from what the nodes state (world/status, EpisodeStats, the
trainer's stats, /rosout), never from a silence: this probe itself is stalled on purpose below, as
a loaded machine stalls it.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from rcl_interfaces.msg import Log
from rclpy.qos import QoSProfile, ReliabilityPolicy

from harness import Probe, ended, last_step_of, settled_hold, stock_graph
from tdec_msgs.msg import EpisodeStats, RewardVector, TrainingStats, WorldStatus
from tdec_sim.ros.plumbing import STATS_QOS, STATUS_QOS
from tdec_sim.ros.world_node import PARAMETERS

WORLD_STALL = 1.5  # seconds: longer than the default action_timeout (1 s) the world must not charge to the agents
AGENT_STOP = 4.0  # seconds: four lockstep timeouts of the default action_timeout
PROBE_STALL = 1.5  # seconds this probe does not spin right after the trainer stops (CI once saw 1.5 s)
MAX_TRAINER_LAG = PARAMETERS["max_trainer_lag"].default  # the world holds while the trainer is more steps behind
ROSOUT_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)  # every node's log lines


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    p.episodes = p.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    p.stats = p.collect(TrainingStats, "/trainer/stats", STATS_QOS)
    p.rewards = p.collect(RewardVector, "/robot2/reward")
    p.status = p.collect(WorldStatus, "/world/status", STATUS_QOS)
    p.rosout = p.collect(Log, "/rosout", ROSOUT_QOS)
    yield p
    p.close()


def test_a_paused_world_a_stopped_agent_a_stopped_then_a_killed_trainer(processes, probe):
    nodes = stock_graph(processes)
    probe.spin_until(lambda: len(probe.episodes) >= 2, 90, "two episodes")

    # The world itself pauses past the action timeout while robot 2's answer is on its way: the answer waits
    # in its queue (or, lost on the way to a process that was not running, is repaired by the writer's next
    # heartbeat: tdec's Fast DDS profile), and the world reads it rather than zero-fill a robot that was never late.
    before = len(probe.episodes)
    os.kill(nodes["agent2"].pid, signal.SIGSTOP)
    time.sleep(0.2)  # well within the timeout: the world waits for robot 2
    os.kill(nodes["world"].pid, signal.SIGSTOP)
    os.kill(nodes["agent2"].pid, signal.SIGCONT)  # it answers into the stopped world
    try:
        time.sleep(WORLD_STALL)
    finally:
        os.kill(nodes["world"].pid, signal.SIGCONT)
    probe.spin_until(lambda: len(probe.episodes) >= before + 1, 60, "the episode across the pause")
    spanning = probe.episodes[before]
    assert spanning.missing_actions == 0, "the world's own pause was charged to the agents as missing actions"

    # A stopped agent: the world zero-fills its actions after each timeout and goes on.
    os.kill(nodes["agent2"].pid, signal.SIGSTOP)
    stopped = len(probe.rewards)
    try:
        probe.spin_until(lambda: sum(r.action_missing for r in probe.rewards[stopped:]) >= 2, 30,
                         "the world to zero-fill the stopped robot 2 twice")
        probe.spin_for(AGENT_STOP)  # the scenario: a stop of several timeouts, the world stepping on its own
    finally:
        os.kill(nodes["agent2"].pid, signal.SIGCONT)
    # After SIGCONT it acts again: a step of robot 2 with its own action. What it sends for the steps it slept
    # through arrives after their timeout: stale, refused and counted (EpisodeStats.rejected_actions), never taken.
    resumed, episodes_then = len(probe.rewards), len(probe.episodes)
    probe.spin_until(lambda: any(not r.action_missing for r in probe.rewards[resumed:]), 30,
                     "robot 2 to act again after SIGCONT")
    probe.spin_until(lambda: len(probe.episodes) > episodes_then, 60, "the episode of the late actions to end")
    assert sum(e.rejected_actions for e in probe.episodes[episodes_then - 1:]) >= 1, \
        "the actions robot 2 sent for steps that had timed out must be refused and counted"

    # A stopped trainer holds the world within the flow-control window; continued, it loses nothing.
    mark = len(probe.status)
    os.kill(nodes["trainer"].pid, signal.SIGSTOP)
    try:
        time.sleep(PROBE_STALL)  # this probe stalls too: nothing below may depend on its timing
        held = settled_hold(probe, probe.status, probe.rewards, mark, timeout=60.0)
        during = probe.status[mark:]
        assert held.held_by == "trainer_lag", held
        assert all(s.trainer_lag <= MAX_TRAINER_LAG + 1 for s in during if s.state == "held"), \
            "the world ran past the flow-control window"
    finally:
        os.kill(nodes["trainer"].pid, signal.SIGCONT)
    probe.spin_until(lambda: last_step_of(probe.rewards) != (held.last_episode, held.last_step), 30,
                     "the world to go on once the trainer continues")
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
