"""A bystander that stops reading a training topic stops nothing: the world steps on, the trainer misses nothing.

The README's stock commands (world, three agents, trainer, default parameters) run lockstep as fast
as the graph goes while a plain subscriber of one robot's observation, reward or action topic (the
way `ros2 topic echo` reads) is suspended with SIGSTOP for 20 s, then continued.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from harness import Probe, ended, stock_graph
from tdec_msgs.msg import EpisodeStats, TrainingStats
from tdec_sim.ros.plumbing import STATS_QOS

STOP_SECONDS = 20.0
HERE = Path(__file__).parent


def received(count_file: Path) -> int:
    return int(count_file.read_text()) if count_file.exists() else 0


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    p.episodes = p.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    p.stats = p.collect(TrainingStats, "/trainer/stats", STATS_QOS)
    yield p
    p.close()


@pytest.mark.parametrize("topic", ["observation", "reward", "action"])
def test_a_suspended_reader_of_a_training_topic_stops_nothing(processes, probe, tmp_path: Path, topic: str):
    count_file = tmp_path / "received"
    nodes = stock_graph(processes)
    nodes["reader"] = processes.start([sys.executable, str(HERE / "plain_subscriber.py"), f"/robot1/{topic}", topic,
                                       str(count_file)], name="reader")
    probe.spin_until(lambda: received(count_file) > 200 and len(probe.episodes) >= 2, 90,
                     f"the reader to receive /robot1/{topic} while the graph steps")
    before = len(probe.episodes)
    # What the stop may cost is counted from here: a graph can lose a message at its start, before any
    # reader stops (CI once saw robot 1's first action miss the world while discovery was still matching).
    lost_before = (probe.stats[-1].missing_transitions, probe.stats[-1].misaligned_messages) if probe.stats else (0, 0)
    os.kill(nodes["reader"].pid, signal.SIGSTOP)
    stopped_at = time.monotonic()
    try:
        # Deliberately 20 s: Fast DDS declares a silent participant gone after its 20 s lease.
        probe.spin_for(STOP_SECONDS)
        during = len(probe.episodes) - before
        assert not ended(nodes), f"{ended(nodes)} ended while the reader was stopped"
    finally:
        os.kill(nodes["reader"].pid, signal.SIGCONT)
    stall = time.monotonic() - stopped_at
    assert during >= 5, f"the world stepped only {during} episodes in {stall:.0f} s with a stopped reader"
    resumed = received(count_file)
    probe.spin_until(lambda: received(count_file) > resumed + 100, 60, "the reader to receive again after SIGCONT")
    steps = sum(e.steps for e in probe.episodes)
    probe.spin_until(lambda: probe.stats and probe.stats[-1].transitions >= steps - 1, 60,
                     f"the trainer to learn from the {steps} steps of the episodes seen so far")
    final = probe.stats[-1]
    assert (final.missing_transitions, final.misaligned_messages) == lost_before, "the stopped reader cost data"
    assert not ended(nodes), f"{ended(nodes)} ended"
    print(f"/robot1/{topic} reader stopped {stall:.1f} s: {during} episodes meanwhile; trainer "
          f"{final.transitions} transitions, {final.missing_transitions} missing")
