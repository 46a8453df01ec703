"""Checkpoints: identical actions after save/load, exact resume, load_actor, and refusal of pickles."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from tdec_policy.core.checkpoint import CheckpointError, load_checkpoint, save_atomic
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.nets import load_actor
from tdec_policy.core.train import load_run, train


def _cfg(algo: str = "madpg_tdec", episodes: int = 4, scenario: str = "navigation"):
    t, a = paper_defaults(scenario)
    t.algo, t.episodes, t.eval_interval, t.eval_episodes = algo, episodes, 2, 2
    t.progress, t.tensorboard, t.checkpoint_interval = False, False, 2
    if scenario != "treasure_hunt":
        t.num_agents = 2
    a.learning_starts, a.batch_size = 60, 32
    return t, a


def test_save_load_gives_identical_actions_and_load_actor_matches(tmp_path: Path) -> None:
    t, a = _cfg()
    train(t, a, tmp_path)
    run, _ = load_run(tmp_path)
    again, _ = load_run(tmp_path)
    obs = np.random.default_rng(0).normal(size=(2, run.spec.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(run.learner.act(obs, explore=False), again.learner.act(obs, explore=False))
    for robot in (1, 2):
        actor = load_actor(tmp_path, robot)
        np.testing.assert_allclose(actor.act(obs[robot - 1]), run.learner.act(obs, explore=False)[robot - 1],
                                   rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.learner.act(obs, explore=True), again.learner.act(obs, explore=True))


@pytest.mark.cross_cpu
@pytest.mark.parametrize("algo", ["madpg_tdec", "qmix_tdec"])
def test_resume_continues_counters_and_matches_an_uninterrupted_run(tmp_path: Path, algo: str) -> None:
    t, a = _cfg(algo, episodes=6)
    full = train(t, a, tmp_path / "full")
    train(t, a, tmp_path / "split", stop_after=3)
    first = load_checkpoint(tmp_path / "split")
    assert first["progress"]["episode"] == 3
    resumed = train(t, a, tmp_path / "split", resume=True)
    assert resumed["episode"] == 6 and resumed["env_steps"] == full["env_steps"] == 6 * 50
    end_full, end_split = load_checkpoint(tmp_path / "full"), load_checkpoint(tmp_path / "split")
    assert end_split["counters"] == end_full["counters"]
    for name, weights in end_full["model"]["networks"].items():
        torch.testing.assert_close(end_split["model"]["networks"][name], weights, rtol=0, atol=0)
    assert resumed["mean_return"] == full["mean_return"]
    rows = (tmp_path / "split" / "train.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4, 5, 6]
    with pytest.raises(FileExistsError):
        train(t, a, tmp_path / "split")


class Payload:
    """Stands in for an attacker's object: unpickling it would call an arbitrary function."""

    def __reduce__(self):
        return (print, ("arbitrary code ran",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_checkpoint_with_a_pickled_object_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "checkpoint.pt"
    torch.save({"format": "tdec-checkpoint", "version": 1, "meta": {"algo": "madpg_tdec"}, "x": Payload()}, bad)
    with pytest.raises(CheckpointError, match="refusing to load"):
        load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="refusing to load"):
        load_actor(bad, 1)
    with bad.open("wb") as f:
        pickle.dump({"format": "tdec-checkpoint"}, f)
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)
    save_atomic(tmp_path / "other.pt", {"meta": {}})
    assert load_checkpoint(tmp_path / "other.pt")["format"] == "tdec-checkpoint"
    torch.save({"not": "ours"}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a tdec checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    assert not list(tmp_path.glob(".*.tmp"))


def test_tabular_checkpoint_round_trips(tmp_path: Path) -> None:
    t, a = _cfg("maq_tdec", episodes=20, scenario="treasure_hunt")
    a.tabular = True
    train(t, a, tmp_path)
    run, _ = load_run(tmp_path)
    obs = np.array([[100.0], [200.0]], np.float32)
    again, _ = load_run(tmp_path)
    np.testing.assert_array_equal(run.learner.q_values(obs[:, 0]), again.learner.q_values(obs[:, 0]))
    assert len(run.learner.rows) > 20


def test_best_checkpoint_is_the_best_evaluation_and_loads_like_a_checkpoint(tmp_path: Path) -> None:
    import csv
    import json

    from tdec_policy.core.evaluate import evaluate_checkpoint

    t, a = _cfg("madpg_tdec", episodes=8)
    t.eval_interval = 1
    result = train(t, a, tmp_path / "full")
    with (tmp_path / "full" / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    returns = [float(r["mean_return"]) for r in rows]
    best = json.loads((tmp_path / "full" / "best.json").read_text())
    assert result["best"] == best
    assert best["episode"] == int(rows[returns.index(max(returns))]["episode"])  # first of the maxima
    assert abs(best["mean_return"] - max(returns)) < 1e-4 * max(1.0, abs(max(returns)))
    best_file = tmp_path / "full" / "best.pt"
    assert load_checkpoint(best_file)["progress"]["episode"] == best["episode"]
    again = evaluate_checkpoint(best_file, 10)  # tdec eval: same fixed seeds as training's evaluations
    assert again["trained_episodes"] == [best["episode"]]
    obs = np.zeros((2, load_run(best_file)[0].spec.obs_dim), np.float32)
    np.testing.assert_allclose(load_actor(best_file, 1).act(obs[0]), load_run(best_file)[0].learner.act(obs, False)[0],
                               rtol=0, atol=1e-6)
    # Sliced and resumed, the run keeps the same best.
    train(t, a, tmp_path / "split", stop_after=3)
    assert train(t, a, tmp_path / "split", resume=True)["best"] == best
    assert (tmp_path / "split" / "best.pt").read_bytes() != b""


def test_resume_drops_log_rows_written_after_the_last_checkpoint(tmp_path: Path) -> None:
    t, a = _cfg("madpg_tdec", episodes=6)
    train(t, a, tmp_path, stop_after=4)  # checkpoint at 4; pretend episodes 5-6 were logged, then a crash
    for name in ("train.csv", "eval.csv"):
        text = (tmp_path / name).read_text()
        (tmp_path / name).write_text(text + text.splitlines()[-1].replace("4,", "5,", 1) + "\n")
    train(t, a, tmp_path, resume=True)
    rows = (tmp_path / "train.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize(("algo", "scenario"), [("madpg_tdec", "navigation"), ("qmix_tdec", "navigation"),
                                                ("distillation", "treasure_hunt")])
def test_a_published_run_acts_and_evaluates_like_its_training_checkpoints(tmp_path: Path, algo: str,
                                                                           scenario: str) -> None:
    import shutil

    from tdec_policy.core.checkpoint import is_model
    from tdec_policy.core.evaluate import evaluate_checkpoint
    from tdec_policy.core.train import publish

    t, a = _cfg(algo, episodes=6, scenario=scenario)
    train(t, a, tmp_path / "full", stop_after=4)  # unfinished: training checkpoints that resume
    shutil.copytree(tmp_path / "full", tmp_path / "published")
    assert publish(tmp_path / "published") and not publish(tmp_path / "published")  # idempotent
    for name in ("checkpoint.pt", "best.pt"):
        full, published = tmp_path / "full" / name, tmp_path / "published" / name
        assert not is_model(load_checkpoint(full)) and is_model(load_checkpoint(published))
        assert published.stat().st_size < 0.4 * full.stat().st_size
        before, after = load_run(full)[0], load_run(published)[0]
        obs = np.random.default_rng(1).normal(size=(200, before.spec.num_agents, before.spec.obs_dim))
        for o in obs.astype(np.float32):
            np.testing.assert_array_equal(before.learner.act(o, explore=False), after.learner.act(o, explore=False))
        assert evaluate_checkpoint(published, 5)["mean_return"] == pytest.approx(
            evaluate_checkpoint(full, 5)["mean_return"], rel=1e-9, abs=1e-9)
    assert not (tmp_path / "published" / "replay.pt").exists()


def test_a_finished_run_is_published_and_refuses_to_resume_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tdec_policy.cli import main
    from tdec_policy.core.checkpoint import is_model

    t, a = _cfg("madpg_tdec", episodes=4)
    train(t, a, tmp_path)
    assert is_model(load_checkpoint(tmp_path)) and is_model(load_checkpoint(tmp_path / "best.pt"))
    assert not (tmp_path / "replay.pt").exists()
    assert main(["train", "--scenario", "navigation", "--num-agents", "2", "--episodes", "8", "--out",
                 str(tmp_path), "--resume", "--progress", "false", "--tensorboard", "false"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "published model" in err and "cannot resume training" in err
