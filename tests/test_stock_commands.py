"""The README's stock commands -- one `ros2 run` per node, default parameters, `--id` for agents -- train.

Nothing but what the README tells a new ROS user to type: the world from its example YAML, three
agents, the trainer (and, for the learning test, the recorder). Their defaults are the training path:
agents explore with the trainer's noise, and the world's flow control waits for the trainer that is
on the graph.

The learning check runs 100 episodes, the issue's figure; the on-policy learner's (mappo_tdec, one
trainer parameter) runs 150. The trainer's defaults are the paper's Table III but for tau (1e-2) and
the warm-up (250 transitions), `ONLINE_OVERRIDES` in `tdec_policy.core.config`: headless `tdec train
--episodes 100` (seeds 1-12) has the last quarter's per-task returns above the first quarter's on every
task in 12 of 12 seeds with them (smallest margin 1.4), and in 2 of 6 with the paper's tau 1e-3 and
1,000 transitions. The graph is not that run: its trainer decays the noise over its `episodes` (200),
and its timing differs run to run. Headless with a longer decay (`--episodes 150`, seeds 1-12), the
first 100 episodes have every task up in 11 of 12 seeds (seed 8: -6.1 on one task; three others by
under 2), but the summed return up in 12 of 12 (+5.6 to +88.0, mean +54.4); a graph run here had
+41.8 summed with one task 4.8 down. So the check is on the summed return.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from harness import Probe, ended, stock_graph
from tdec_msgs.msg import Action, EpisodeStats, TrainingStats
from tdec_policy.core.config import ONLINE_OVERRIDES
from tdec_sim.ros.plumbing import STATS_QOS, TRAINING_QOS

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
        assert last.sum() > first.sum(), \
            f"summed return, first quarter {first.sum():.1f}, last {last.sum():.1f} (per task {first.round(1)}, " \
            f"{last.round(1)})"
        assert final.updates > 0 and probe.episodes[-1].missing_actions == 0
    finally:
        probe.close()


# Headless, `tdec train --algo mappo_tdec --episodes 150 --set ppo_rollout_steps=500` (the trainer's default),
# seeds 1-12: the last 25 episodes' summed return above the first 25's in 12 of 12, by 32.6 to 115.2 (mean 67.9).
# At 100 episodes the smallest rise was 7.7, hence 150. Per task it is not robust that early (8 of 12 at 100).
ON_POLICY_EPISODES = 150


def test_the_stock_commands_train_mappo_tdec_on_policy_with_one_parameter(processes, ros_domain):
    """`trainer --ros-args -p algo:=mappo_tdec` beside the stock world and agents: it learns, and only from
    transitions its current policy took (the agents' samples carry the weights version and log-probability)."""
    probe = make_probe()
    actions = {rid: probe.collect(Action, f"/robot{rid}/action", TRAINING_QOS) for rid in (1, 2, 3)}
    try:
        nodes = stock_graph(processes, trainer_params=("algo:=mappo_tdec",))
        final = wait_for_learning(probe, ON_POLICY_EPISODES, 900)
        assert not ended(nodes), f"{ended(nodes)} ended"
        assert (final.missing_transitions, final.misaligned_messages) == (0, 0)
        returns = np.array([sum(e.task_returns) for e in probe.episodes[:ON_POLICY_EPISODES]])
        first, last = returns[:25].mean(), returns[-25:].mean()
        assert last > first, f"summed return, first 25 episodes {first:.1f}, last 25 {last:.1f}"

        rollout = ONLINE_OVERRIDES["ppo_rollout_steps"]
        learned = final.transitions - final.off_policy_dropped
        # Each update learns from the world's granted share, whole: 10 episodes of 50 steps, all on-policy, but for
        # the step the trainer missed at its start.
        assert final.updates >= 5 and learned + final.skipped_at_join >= final.updates * rollout, \
            f"{final.updates} updates, each on {rollout} on-policy transitions; {learned} were learned from"
        assert final.off_policy_dropped <= 0.02 * final.transitions, \
            f"{final.off_policy_dropped} of {final.transitions} dropped: the world must hold while the trainer updates"
        steps: dict[tuple[int, int], list[int]] = {}
        for rid, sent in actions.items():
            versions = [a.policy_version for a in sent]
            assert versions == sorted(versions), f"robot {rid}'s weights versions must only increase"
            assert all(np.isfinite(a.log_prob) for a in sent), "exploring on-policy agents send log-probabilities"
            assert any(abs(v) > 1.0 for a in sent for v in a.data), "the Gaussian samples are sent unclipped"
            for a in sent:
                steps.setdefault((a.episode, a.step), []).append(a.policy_version)
        mixed = sum(len(set(v)) > 1 for (episode, _), v in steps.items() if episode < ON_POLICY_EPISODES - 1)
        assert final.off_policy_dropped >= mixed, \
            f"{mixed} steps were acted with mixed weights versions, but only {final.off_policy_dropped} were dropped"
        assert len({v for vs in steps.values() for v in vs}) >= 5, "the agents act with each new policy"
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
