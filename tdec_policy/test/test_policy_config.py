"""Paper defaults per simulation and CLI overrides of every field."""

from __future__ import annotations

import pytest

from tdec_policy.cli import build_configs, build_parser, parse_seeds
from tdec_policy.core.config import AlgoConfig, TrainConfig, apply_overrides, field_docs, paper_defaults


def test_paper_tables() -> None:
    t, a = paper_defaults("treasure_hunt")  # Table I
    assert (a.gamma, a.lr, a.batch_size, a.buffer_size, a.epsilon_init, a.hidden_sizes) == (
        0.99, 1e-3, 64, 100_000, 0.1, (16, 16))
    assert (t.episodes, t.max_steps) == (25_000, 20)
    t, a = paper_defaults("navigation")  # Table III
    assert (a.gamma, a.lr_critic, a.lr_actor, a.tau, a.batch_size, a.buffer_size, a.sigma_init, a.hidden_sizes) == (
        0.95, 1e-3, 1e-2, 1e-3, 64, 100_000, 0.3, (32, 32))
    assert (t.episodes, t.max_steps) == (20_000, 50)
    t, a = paper_defaults("dynamic_targets")  # Table IV
    assert (a.lr_actor, a.batch_size, a.buffer_size, a.sigma_init, a.hidden_sizes) == (
        1e-3, 256, 200_000, 0.2, (64, 64))
    assert t.episodes == 35_000
    # ours on every world: the value learners' TD targets stay inside the return range (QMIX diverges on B without)
    assert all(paper_defaults(s)[1].clip_targets for s in ("treasure_hunt", "navigation", "dynamic_targets"))
    # ours on A: Distillation's student matches the teachers composed by their maximum (A's reward is a
    # disjunction of its targets); elsewhere the mean KL of Rusu et al.
    assert paper_defaults("treasure_hunt")[1].distill_match == "max"
    assert paper_defaults("navigation")[1].distill_match == paper_defaults("dynamic_targets")[1].distill_match == "mean"


def test_every_field_is_documented_and_overridable() -> None:
    docs = {**field_docs(TrainConfig), **field_docs(AlgoConfig)}
    t, a = apply_overrides(TrainConfig(), AlgoConfig(), {"hidden-sizes": "8, 4", "tabular": "true", "utd": "0.5",
                                                         "eval_interval": "7", "buffer_size": "1e4"})
    assert a.hidden_sizes == (8, 4) and a.tabular and a.utd == 0.5 and t.eval_interval == 7 and a.buffer_size == 10_000
    with pytest.raises(KeyError, match="unknown hyper-parameter"):
        apply_overrides(TrainConfig(), AlgoConfig(), {"nonsense": "1"})
    from dataclasses import fields

    assert all(docs.get(f.name) for f in [*fields(TrainConfig), *fields(AlgoConfig)])


def test_cli_layers_defaults_set_and_flags() -> None:
    args = build_parser().parse_args(["train", "--scenario", "dynamic_targets", "--algo", "madpg", "--out", "x",
                                      "--set", "tau=0.01", "--lr-actor", "0.002", "--episodes", "5"])
    t, a = build_configs(args)
    assert (t.algo, t.episodes, t.scenario) == ("madpg", 5, "dynamic_targets")
    assert (a.tau, a.lr_actor, a.batch_size) == (0.01, 0.002, 256)
    assert parse_seeds("1-3,7") == [1, 2, 3, 7]


def test_train_env_kwargs_shape_the_training_env_alone_and_survive_a_checkpoint(tmp_path) -> None:
    """Reward shaping: the learner trains on the shaped world; its evaluations (and so the pick, the test and
    `tdec eval`) score the world of env_kwargs, here the paper's contact penalty of -1."""
    from tdec_policy.core.train import build_run, load_run, save_run

    t, a = apply_overrides(*paper_defaults("navigation"), {"algo": "mappo_tdec",
                                                         "train_env_kwargs": '{"collision_penalty": -0.25}'})
    run = build_run(t, a)
    assert (run.runner.env.collision_penalty, run.eval_runner.env.collision_penalty) == (-0.25, -1.0)
    save_run(run, tmp_path, with_replay=False)
    loaded, _ = load_run(tmp_path / "checkpoint.pt")
    assert (loaded.runner.env.collision_penalty, loaded.eval_runner.env.collision_penalty) == (-0.25, -1.0)
