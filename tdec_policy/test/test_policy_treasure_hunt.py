"""Simulation A, the treasure hunt: tabular MAQ-TDec solves it; a diverging neural MAQ-TDec is caught early."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import pytest
import torch

from tdec_policy.core.config import paper_defaults
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.train import VALUE_RATIO_ALARM, train


@pytest.mark.cross_cpu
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


def _maq_tdec_run(episodes: int) -> tuple:
    t, a = paper_defaults("treasure_hunt")
    t.algo, t.episodes, t.seed = "maq_tdec", episodes, 1
    t.eval_interval, t.progress, t.tensorboard, t.save_replay = 0, False, False, False
    return t, a


@pytest.mark.cross_cpu
def test_table_i_lr_keeps_every_td_target_inside_the_return_bound(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Table I's lr keeps every TD target inside max|r| / (1 - gamma) over 600 episodes: the
    largest ratio stays below the alarm, with no warning."""
    t, a = _maq_tdec_run(600)
    with caplog.at_level(logging.WARNING, logger="tdec_policy.core.train"):
        train(t, a, tmp_path)
    ratios = _value_ratios(tmp_path)
    assert len(ratios) > 500  # updates began after learning_starts and every episode logged its ratio
    assert max(ratios) < VALUE_RATIO_ALARM, max(ratios)
    assert "the values are diverging" not in caplog.text


def test_values_beyond_the_return_bound_are_flagged_from_the_first_update(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    """Sub-Q values 10,000 above every return the rewards allow (what a diverging run reaches) give
    TD targets ~25x the bound at once, and training warns. The state is set, not waited for: 30x
    Table I's lr diverged by episode 446 on one CPU but stayed at 0.93x the bound on another, so a
    run left to diverge tests the CPU's kernels, not the alarm."""
    import tdec_policy.core.train as train_module

    build_run = train_module.build_run

    def build_run_with_inflated_values(*args, **kwargs):
        run = build_run(*args, **kwargs)
        with torch.no_grad():
            for nets in (run.learner.online, run.learner.target):
                nets["q"].layers[-1].bias += 10_000.0
        return run

    monkeypatch.setattr(train_module, "build_run", build_run_with_inflated_values)
    t, a = _maq_tdec_run(150)
    with caplog.at_level(logging.WARNING, logger="tdec_policy.core.train"):
        train(t, a, tmp_path)
    ratios = _value_ratios(tmp_path)
    assert ratios and ratios[0] > 20.0, ratios[:3]  # gamma * 10,000 over a bound of max|r| / (1 - gamma) = 400
    assert "the values are diverging (clip_targets holds the targets inside)" in caplog.text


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
