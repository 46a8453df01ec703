"""Reference policies: every robot agrees on the assignment, and assign-and-steer far outscores random."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from tdec_policy.cli import main
from tdec_policy.core.reference import POLICIES, assignment, evaluate_reference, steer_policy
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_sim.core.scenarios import make_env


@pytest.mark.parametrize("scenario", ["navigation", "dynamic_targets"])
def test_every_robot_computes_the_same_one_to_one_assignment_from_its_own_observation(scenario: str) -> None:
    env = make_env(scenario)
    layout = env.observation_layout()
    act = steer_policy(layout)
    rng = np.random.default_rng(0)
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        for _ in range(env.max_steps):  # along the episode the controller drives, near-ties included
            views = [assignment(i, obs[a], layout) for i, a in enumerate(env.possible_agents)]
            for view in views[1:]:
                np.testing.assert_array_equal(view, views[0])
            assert sorted(views[0]) == list(range(env.num_robots))  # N robots, N targets: a permutation
            obs, *_ = env.step({a: act(i, obs[a], rng) for i, a in enumerate(env.possible_agents)})


def test_standing_still_keeps_every_robot_where_it_starts_and_scores_its_episodes() -> None:
    env = make_env("navigation")
    act = POLICIES["still"](env.observation_layout())
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=TEST_SEED_BASE)
    start = [obs[a][:2].copy() for a in env.possible_agents]
    total = 0.0
    for _ in range(env.max_steps):
        obs, rewards, *_ = env.step({a: act(i, obs[a], rng) for i, a in enumerate(env.possible_agents)})
        total += sum(rewards.values())
    for a, position in zip(env.possible_agents, start, strict=True):
        np.testing.assert_array_equal(obs[a][:2], position)
    assert evaluate_reference("navigation", "still", 1)["mean_return"] == pytest.approx(total)


@pytest.mark.cross_cpu
@pytest.mark.parametrize(("scenario", "margin"), [("navigation", 100.0), ("dynamic_targets", 150.0)])
def test_assign_and_steer_outscores_random_actions(scenario: str, margin: float) -> None:
    steer = evaluate_reference(scenario, "steer", 20)
    random = evaluate_reference(scenario, "random", 20)
    assert steer["mean_return"] > random["mean_return"] + margin, (steer["mean_return"], random["mean_return"])
    assert steer["success_rate"] >= 0.5 and random["success_rate"] <= 0.1


def test_reference_command_prints_the_score_and_refuses_a_world_without_targets(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reference", "--scenario", "navigation", "--policy", "steer", "--episodes", "3"]) == 0
    assert "steer on navigation, 3 episodes: mean return" in capsys.readouterr().out
    with pytest.raises(ValueError, match="robots and targets"):
        evaluate_reference("treasure_hunt", "steer", 1)


ALGORITHMS_GUIDE = Path(__file__).resolve().parents[2] / "docs" / "algorithms.md"


def guide_reference_table() -> dict[tuple[str, str], tuple[float, float]]:
    """The algorithms guide's table of reference figures: (scenario, policy) -> (return, success %)."""
    worlds = {"B, navigation": "navigation", "C, moving targets": "dynamic_targets"}
    figures = {}
    for line in ALGORITHMS_GUIDE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        found = [re.fullmatch(r"(−?[\d.]+), ([\d.]+) %", c) for c in cells[1:]]
        if len(cells) == 3 and cells[0] in worlds and all(found):  # other tables name the worlds too
            for policy, match in zip(("random", "steer"), found, strict=True):
                ret, success = match.groups()
                figures[(worlds[cells[0]], policy)] = (float(ret.replace("−", "-")), float(success))
    return figures


RECORDS = Path(__file__).resolve().parents[2] / "results" / "baselines" / "reference"
REPLAYED = 20  # the first episodes of each record replayed: any change of the law, the world or a seed moves them


@pytest.mark.cross_cpu
def test_the_guides_reference_figures_are_their_records_and_the_records_replay() -> None:
    """The algorithms guide's four figures (random and steer on B and C) are the means of their 1,000-episode records
    (results/baselines/reference/, written by the command each record holds), and the first episodes of each
    record, replayed by tdec reference now, give the recorded returns and successes exactly: the figures are what
    the code prints, without scoring 4,000 episodes in the suite."""
    figures = guide_reference_table()
    assert len(figures) == 4
    for (scenario, policy), (ret, success) in figures.items():
        record = json.loads((RECORDS / f"{scenario}_{policy}.json").read_text())
        trials = record["trials"]
        assert record["command"].startswith(f"tdec reference --scenario {scenario} --policy {policy} --episodes 1000")
        assert [t["seed"] for t in trials] == [record["seed_base"] + j for j in range(1000)]
        mean, rate = np.mean([t["return"] for t in trials]), np.mean([t["success"] for t in trials])
        assert mean == pytest.approx(record["mean_return"], rel=1e-12) and rate == record["success_rate"]
        assert (round(mean, 1), round(100 * rate, 1)) == (ret, success), (scenario, policy)
        replayed = evaluate_reference(scenario, policy, REPLAYED, seed_base=record["seed_base"], per_episode=True)
        assert [t["success"] for t in replayed["trials"]] == [t["success"] for t in trials[:REPLAYED]]
        np.testing.assert_allclose([t["return"] for t in replayed["trials"]], [t["return"] for t in trials[:REPLAYED]],
                                   rtol=1e-9, atol=0)
