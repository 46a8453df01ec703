"""The published best models (results/<sim>/) load as they are, out of a fresh clone.

Each pick's published test is the mean of its 1,000 recorded trials (<algo>/test_trials.csv), and the
committed model replays every 10th of them as `tdec eval` plays it, on any x86-64 CPU: acting is
bit-identical across CPUs (docs/reproducing.md, "Across machines"), so the check is to 1e-9 and a model
one bit away fails it. The whole 1,000-trial tests took 11 of the suite's 42 CPU-minutes; the sample
takes a tenth (`scripts/retest_picks.py --all` re-runs them all). The agent node deploys
each published actor (madpg, madpg_tdec, mappo, mappo_tdec: the learners that export actors).
"""

from __future__ import annotations

import array
import json
from pathlib import Path

import numpy as np
import pytest

from harness import Probe
from tdec_msgs.msg import Action, Observation
from tdec_policy.core.algos import algo_info
from tdec_policy.core.nets import load_actor
from tdec_policy.core.reproduce import TEST_TRIALS_CSV, read_trials
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_sim.ros.plumbing import TRAINING_QOS

RESULTS = Path(__file__).resolve().parent.parent / "results"
PUBLISHED = sorted(RESULTS.glob("*/results.json"))
MODELS = [(path.parent, algo, entry["best_model"]) for path in PUBLISHED
          for algo, entry in json.loads(path.read_text())["algorithms"].items() if entry["best_model"]]


def test_the_results_publish_best_models_for_simulations_a_and_b() -> None:
    sims = {json.loads(p.read_text())["sim"] for p in PUBLISHED}
    assert {"A", "B"} <= sims, f"results/ holds {sorted(sims)}"
    assert {algo for folder, algo, _ in MODELS if folder.name == "A"} >= {"maq_tdec"}
    assert {algo for folder, algo, _ in MODELS if folder.name == "B"} >= {"madpg_tdec"}


SAMPLE_EVERY = 10  # the replayed sample: every 10th test trial, 100 of 1,000


def trial_record(folder: Path, algo: str) -> list[dict]:
    return read_trials(folder / algo / TEST_TRIALS_CSV)


@pytest.mark.parametrize(("folder", "algo", "model"), MODELS, ids=[f"{f.name}-{a}" for f, a, _ in MODELS])
def test_a_published_test_is_the_mean_of_its_trial_record(folder: Path, algo: str, model: dict) -> None:
    """Each pick's published test is the mean of its 1,000 recorded trials (test_trials.csv) on tdec eval's seeds."""
    trials = trial_record(folder, algo)
    assert [t["seed"] for t in trials] == [TEST_SEED_BASE + j for j in range(model["trials"])]
    returns = np.array([t["return"] for t in trials])
    assert float(returns.mean()) == pytest.approx(model["mean_return"], rel=1e-12)
    assert float(returns.std()) == pytest.approx(model["std_return"], rel=1e-9)
    flags = [t["success"] for t in trials]
    assert (None if None in flags else float(np.mean(flags))) == model["success_rate"]


@pytest.mark.cross_cpu
@pytest.mark.parametrize(("folder", "algo", "model"), MODELS, ids=[f"{f.name}-{a}" for f, a, _ in MODELS])
def test_a_published_best_model_replays_a_sample_of_its_test_trials(folder: Path, algo: str, model: dict) -> None:
    """Every 10th of the pick's 1,000 test trials, replayed from the committed model as tdec eval plays it,
    gives its recorded return and success (acting is bit-identical across CPUs). With the test above, the
    model is the one whose 1,000-trial test is published; ``scripts/retest_picks.py --all`` re-runs the
    whole test of every pick."""
    from tdec_policy.core.rollout import episode_outcome
    from tdec_policy.core.train import load_run

    run, ckpt = load_run(folder / model["file"])
    assert ckpt["meta"]["algo"] == algo
    sample = trial_record(folder, algo)[::SAMPLE_EVERY]
    replayed = [episode_outcome(run.eval_runner, t["seed"]) for t in sample]
    assert [s for _, s in replayed] == [t["success"] for t in sample]
    np.testing.assert_allclose([r for r, _ in replayed], [t["return"] for t in sample], rtol=1e-9, atol=0)


@pytest.mark.cross_cpu
def test_the_replayed_sample_fails_for_the_b_pick_with_its_actor_weights_one_bit_away() -> None:
    """The replay is not merely strict on paper: moving every actor weight of B's pick by one float32 ulp
    moves its sampled returns beyond the tolerance, so a wrong model (another run's, a retrained one, a
    corrupted file) cannot pass it."""
    import torch

    from tdec_policy.core.rollout import episode_outcome
    from tdec_policy.core.train import load_run

    folder, algo, model = next(m for m in MODELS if m[0].name == "B" and m[1] == "madpg_tdec")
    run, _ = load_run(folder / model["file"])
    with torch.no_grad():
        for p in run.learner.actor.parameters():
            p.copy_(torch.nextafter(p, torch.full_like(p, torch.inf)))
    sample = trial_record(folder, algo)[::SAMPLE_EVERY]
    moved = [abs(episode_outcome(run.eval_runner, t["seed"])[0] - t["return"]) > 1e-9 * abs(t["return"])
             for t in sample]
    assert sum(moved) >= len(sample) // 2, f"only {sum(moved)} of {len(sample)} sampled trials moved"


ACTORS = [(folder, algo, model) for folder, algo, model in MODELS if algo_info(algo).exports_actors]


@pytest.mark.parametrize(("folder", "algo", "model"), ACTORS, ids=[f"{f.name}-{a}" for f, a, _ in ACTORS])
def test_the_agent_node_deploys_a_published_actor(processes, ros_domain, folder: Path, algo: str,
                                                  model: dict) -> None:
    checkpoint = folder / model["file"]
    actor = load_actor(checkpoint, 1)
    probe = Probe()
    try:
        obs_pub = probe.node.create_publisher(Observation, "/robot1/observation", TRAINING_QOS)
        actions = probe.collect(Action, "/robot1/action", TRAINING_QOS)
        processes.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", f"checkpoint:={checkpoint}")
        probe.spin_until(lambda: obs_pub.get_subscription_count() > 0 and probe.publishers_matched("/robot1/action"),
                         30, "the agent to subscribe and publish")
        x = np.linspace(-0.5, 0.5, actor.obs_dim).astype(np.float32)
        msg = Observation(robot_id=1, episode=1, step=0)
        msg.data = array.array("f", x.tobytes())
        obs_pub.publish(msg)
        probe.spin_until(lambda: len(actions) > 0, 30, "the agent's action")
        np.testing.assert_allclose(actions[-1].data, actor.act(x), rtol=1e-5, atol=1e-6)
    finally:
        probe.close()
