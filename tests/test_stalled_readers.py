"""Bystanders that stop reading the training topics stop nothing: the world steps on, the trainer misses nothing.

The README's stock commands (world, three agents, trainer, default parameters) run lockstep as fast
as the graph goes while three plain subscribers, of robot 1's observation, reward and action topics
(the way `ros2 topic echo` reads), are suspended together with SIGSTOP for 20 s, then continued. One
graph serves the three readers: each only reads it. What the test concludes comes from what the
nodes report (EpisodeStats, TrainingStats, each reader's count), never from a window of silence.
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

STOP_SECONDS = 25.0  # Fast DDS declares a silent participant gone after its 20 s lease: the stop outlasts it by 5 s,
# not on its edge (at 20 s the readers resume as their writers drop them; once they did not receive again in 60 s)
EPISODES_WHILE_STOPPED = 5
TOPICS = ("observation", "reward", "action")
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


def test_suspended_readers_of_the_training_topics_stop_nothing(processes, probe, tmp_path: Path):
    counts = {topic: tmp_path / f"received_{topic}" for topic in TOPICS}
    nodes = stock_graph(processes)
    readers = {topic: processes.start([sys.executable, str(HERE / "plain_subscriber.py"), f"/robot1/{topic}", topic,
                                       str(counts[topic])], name=f"reader-{topic}") for topic in TOPICS}
    probe.spin_until(lambda: all(received(c) > 200 for c in counts.values()) and len(probe.episodes) >= 2, 90,
                     "every reader to receive its topic while the graph steps")
    before = len(probe.episodes)
    # What the stop may cost is counted from here: a graph can lose a message at its start, before any
    # reader stops (CI once saw robot 1's first action miss the world while discovery was still matching).
    lost_before = (probe.stats[-1].missing_transitions, probe.stats[-1].misaligned_messages) if probe.stats else (0, 0)
    for reader in readers.values():
        os.kill(reader.pid, signal.SIGSTOP)
    stopped_at = time.monotonic()
    try:
        probe.spin_until(lambda: len(probe.episodes) >= before + EPISODES_WHILE_STOPPED, 120,
                         f"{EPISODES_WHILE_STOPPED} episodes while the readers are stopped")
        probe.spin_for(max(STOP_SECONDS - (time.monotonic() - stopped_at), 0.0))  # the scenario: past the lease
        during = len(probe.episodes) - before
        assert not ended({**nodes, **readers}), f"{ended({**nodes, **readers})} ended while the readers were stopped"
    finally:
        for reader in readers.values():
            os.kill(reader.pid, signal.SIGCONT)
    stall = time.monotonic() - stopped_at
    resumed = {topic: received(c) for topic, c in counts.items()}
    probe.spin_until(lambda: all(received(counts[t]) > resumed[t] + 100 for t in TOPICS), 60,
                     "every reader to receive again after SIGCONT")
    steps = sum(e.steps for e in probe.episodes)
    probe.spin_until(lambda: probe.stats and probe.stats[-1].transitions >= steps - 1, 60,
                     f"the trainer to learn from the {steps} steps of the episodes seen so far")
    final = probe.stats[-1]
    assert (final.missing_transitions, final.misaligned_messages) == lost_before, "the stopped readers cost data"
    assert not ended(nodes), f"{ended(nodes)} ended"
    print(f"readers of /robot1/{{{','.join(TOPICS)}}} stopped {stall:.1f} s: {during} episodes meanwhile; trainer "
          f"{final.transitions} transitions, {final.missing_transitions} missing")
