"""Simulation A, the treasure hunt: tabular MAQ-TDec solves it; a diverging neural MAQ-TDec is caught early."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import pytest

from tdec_policy.core.config import paper_defaults
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.train import VALUE_RATIO_ALARM, train


def test_tabular_maq_tdec_reaches_95_percent_success(tmp_path: Path) -> None:
    """`tdec train --tabular true` alone: the tabular form brings its own settings (config.TABULAR_DEFAULTS).

    The scenario's default: no stop at success, so holding both targets (+8 per step for the team) is the
    optimum, and success is judged at the final step. Exact tables with the shared cooperative reward of
    Remark 1: every agent's sub-Qs are the same function, so the agents' joint argmaxes agree. alpha = 1
    suits the deterministic grid; mildly optimistic tables and a steady epsilon keep exploring the
    1296 x 25 entries per task (zero tables are pessimistic here, rewards reach +4 per step and task).
    """
    from tdec_policy.cli import build_configs, build_parser, main

    argv = ["train", "--scenario", "treasure_hunt", "--algo", "maq_tdec", "--tabular", "true", "--episodes", "6000",
            "--out", str(tmp_path), "--eval-interval", "0", "--progress", "false", "--tensorboard", "false",
            "--save-replay", "false"]
    _, a = build_configs(build_parser().parse_args(argv))
    assert (a.tabular, a.tabular_lr, a.tabular_init, a.gamma, a.epsilon_init, a.epsilon_final) == (
        True, 1.0, 40.0, 0.95, 0.3, 0.3)
    assert a.team_reward, "simulation A's defaults use Remark 1's shared cooperative reward"
    assert main(argv) == 0
    result = evaluate_checkpoint(tmp_path, episodes=200)
    assert result["success_rate"] >= 0.95, result


def test_the_tabular_defaults_yield_to_values_the_user_sets() -> None:
    from tdec_policy.core.config import apply_overrides

    _, a = apply_overrides(*paper_defaults("treasure_hunt"), {"tabular": "true", "gamma": "0.9"})
    assert (a.gamma, a.epsilon_init, a.epsilon_final) == (0.9, 0.3, 0.3)
    _, neural = apply_overrides(*paper_defaults("treasure_hunt"), {"tabular": "false"})
    assert (neural.gamma, neural.epsilon_init) == (0.99, 0.1), "the neural form keeps Table I"


def _value_ratios(run: Path) -> list[float]:
    with (run / "train.csv").open() as f:
        return [float(r["value_ratio"]) for r in csv.DictReader(f) if r["value_ratio"]]


@pytest.mark.parametrize(("lr", "diverges"), [(1e-3, False), (3e-2, True)])
def test_td_targets_beyond_the_return_bound_flag_a_diverging_run_within_600_episodes(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, lr: float, diverges: bool) -> None:
    """Table I's lr keeps every TD target inside max|r| / (1 - gamma); 30x that lr breaks the bound
    (measured before clip_targets was A's default: at episode 446, the loss at 6,000 by episode 1,000)
    and training says so."""
    t, a = paper_defaults("treasure_hunt")
    t.algo, t.episodes, t.seed = "maq_tdec", 600, 1
    t.eval_interval, t.progress, t.tensorboard, t.save_replay = 0, False, False, False
    a.lr = lr
    with caplog.at_level(logging.WARNING, logger="tdec_policy.core.train"):
        train(t, a, tmp_path)
    ratios = _value_ratios(tmp_path)
    assert len(ratios) > 500  # updates began after learning_starts and every episode logged its ratio
    assert (max(ratios) > VALUE_RATIO_ALARM) == diverges, max(ratios)
    assert ("the values are diverging" in caplog.text) == diverges


@pytest.mark.parametrize("clip", [False, True])
def test_clip_targets_projects_td_targets_onto_the_return_range_the_rewards_allow(clip: bool) -> None:
    import torch

    from tdec_policy.core.algos import make_algo
    from tdec_policy.core.rollout import env_factory
    from tdec_policy.core.spec import spec_from_env

    _, a = paper_defaults("treasure_hunt")
    a.clip_targets = clip
    spec = spec_from_env(env_factory("treasure_hunt")(), seed=0)
    learner = make_algo("maq_tdec", spec, a, seed=0)
    reward = torch.tensor([-2.0, 4.0, 1.0])
    target = torch.tensor([-500.0, 100.0, 900.0])
    learner._watch_targets(reward, target)
    assert learner._value_ratio == pytest.approx(900.0 / 400.0)  # gamma 0.99: returns in [-200, 400]
    assert target.tolist() == ([-200.0, 100.0, 400.0] if clip else [-500.0, 100.0, 900.0])
