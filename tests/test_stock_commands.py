"""The README's stock commands -- one `ros2 run` per node, default parameters, `--id` for agents -- train.

Nothing but what the README tells a new ROS user to type: the world from its example YAML, three
agents, the trainer (and, for the learning test, the recorder). Their defaults are the training path:
agents explore with the trainer's noise, and the world's flow control waits for the trainer that is
on the graph.

The learning check runs 100 episodes, the issue's figure. The trainer's defaults are the paper's
Table III but for tau (1e-2) and the warm-up (250 transitions), `ONLINE_OVERRIDES` in
`tdec_policy.core.config`: headless `tdec train --episodes 100` (seeds 1-12) has the last quarter's
per-task returns above the first quarter's on every task in 12 of 12 seeds with them (smallest margin
1.4), and in 2 of 6 with the paper's tau 1e-3 and 1,000 transitions.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from harness import Probe, ended, stock_graph
from tdec_msgs.msg import EpisodeStats, TrainingStats
from tdec_sim.ros.plumbing import STATS_QOS

HERE = Path(__file__).parent


def make_probe() -> Probe:
    p = Probe()
    p.episodes = p.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    p.stats = p.collect(TrainingStats, "/trainer/stats", STATS_QOS)
    return p


def wait_for_learning(probe: Probe, episodes: int, timeout: float) -> TrainingStats:
    """Wait for ``episodes`` episodes and for the trainer to have learned from all their steps."""
    probe.spin_until(lambda: len(probe.episodes) >= episodes, timeout, f"{episodes} episodes")
    steps = sum(e.steps for e in probe.episodes[:episodes])
    probe.spin_until(lambda: bool(probe.stats) and probe.stats[-1].transitions >= steps - 1, 60,
                     f"the trainer to learn from the {steps} steps of {episodes} episodes")
    return probe.stats[-1]


LEARNING_EPISODES = 100


@pytest.mark.cross_cpu
def test_the_stock_commands_train_without_losing_a_transition(processes, ros_domain, tmp_path: Path):
    probe = make_probe()
    try:
        nodes = stock_graph(processes, bag=tmp_path / "bag")
        final = wait_for_learning(probe, LEARNING_EPISODES, 900)
        assert not ended(nodes), f"{ended(nodes)} ended"
        assert (final.missing_transitions, final.misaligned_messages) == (0, 0)
        returns = np.array([e.task_returns for e in probe.episodes[:LEARNING_EPISODES]])
        quarter = LEARNING_EPISODES // 4
        first, last = returns[:quarter].mean(axis=0), returns[-quarter:].mean(axis=0)
        assert (last > first).all(), f"per-task returns, first quarter {first.round(1)}, last {last.round(1)}"
        assert final.updates > 0 and probe.episodes[-1].missing_actions == 0
    finally:
        probe.close()


def test_a_slow_trainer_with_default_parameters_loses_nothing(processes, ros_domain):
    probe = make_probe()
    try:
        trainer = [sys.executable, str(HERE / "slow_trainer.py"), "0.003"]  # 3 ms per message, 9 messages a step
        nodes = stock_graph(processes, trainer=trainer)
        final = wait_for_learning(probe, 6, 180)
        assert not ended(nodes), f"{ended(nodes)} ended"
        assert (final.missing_transitions, final.misaligned_messages) == (0, 0)
        assert final.transitions >= 6 * 50 - 1
        world_log = processes.log_of(nodes["world"])
        assert "the trainer is" in world_log, "the world's flow control should have held it for the slow trainer"
    finally:
        probe.close()
