"""Exact tabular MAQ-TDec (eq. 12, Algorithm 1's tabular form) solves simulation A, the treasure hunt."""

from __future__ import annotations

from pathlib import Path

from tdec_policy.core.config import paper_defaults
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.train import train


def test_tabular_maq_tdec_reaches_95_percent_success(tmp_path: Path) -> None:
    t, a = paper_defaults("treasure_hunt")
    t.algo, t.episodes, t.seed = "maq_tdec", 6000, 1
    t.eval_interval, t.progress, t.tensorboard, t.save_replay = 0, False, False, False
    # The scenario's default: no stop at success, so holding both targets (+8 per step for the
    # team) is the optimum, and success is judged at the final step.
    # Exact tables with the shared cooperative reward of Remark 1: every agent's sub-Qs are the
    # same function, so the agents' joint argmaxes agree. alpha = 1 suits the deterministic grid;
    # mildly optimistic tables and a steady epsilon keep exploring the 1296 x 25 entries per task
    # (zero tables are pessimistic here, rewards reach +4 per step and task).
    a.tabular, a.tabular_lr, a.tabular_init = True, 1.0, 40.0
    assert a.team_reward, "simulation A's defaults use Remark 1's shared cooperative reward"
    a.gamma, a.epsilon_init, a.epsilon_final = 0.95, 0.3, 0.3
    train(t, a, tmp_path)
    result = evaluate_checkpoint(tmp_path, episodes=200)
    assert result["success_rate"] >= 0.95, result
