"""The published best models (results/<sim>/) load as they are, out of a fresh clone.

`tdec eval` on each best model gives exactly the test numbers the results report (the same 1,000
deterministic trials), on any x86-64 CPU: acting is bit-identical across CPUs (docs/reproducing.md,
"Across machines"), so the check is exact and a model one bit away fails it. The agent node deploys
each published actor (madpg, madpg_tdec, mappo, mappo_tdec: the learners that export actors).
"""

from __future__ import annotations

import array
import json
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from harness import Probe
from tdec_msgs.msg import Action, Observation
from tdec_policy.core.algos import algo_info
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.nets import load_actor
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


@pytest.fixture(scope="module")
def published_tests(request: pytest.FixtureRequest) -> Iterator[dict[str, Future]]:
    """The 1,000-trial tests of the selected published models, run on every core at once, in the order the
    tests ask for them (one after another they took 8 minutes here). Each is what ``tdec eval`` runs."""
    selected = [item.callspec.id for item in request.session.items
                if item.originalname == "test_tdec_eval_of_a_published_best_model_gives_its_published_test"]
    models = {f"{folder.name}-{algo}": (folder, model) for folder, algo, model in MODELS}
    with ProcessPoolExecutor(max_workers=min(os.cpu_count() or 1, len(selected)),
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        yield {key: pool.submit(evaluate_checkpoint, models[key][0] / models[key][1]["file"],
                                models[key][1]["trials"]) for key in selected}


@pytest.mark.cross_cpu
@pytest.mark.parametrize(("folder", "algo", "model"), MODELS, ids=[f"{f.name}-{a}" for f, a, _ in MODELS])
def test_tdec_eval_of_a_published_best_model_gives_its_published_test(folder: Path, algo: str, model: dict,
                                                                    published_tests: dict[str, Future]) -> None:
    result = published_tests[f"{folder.name}-{algo}"].result()
    assert result["algo"] == algo
    assert result["success_rate"] == model["success_rate"]
    assert result["mean_return"] == pytest.approx(model["mean_return"], rel=1e-9)


@pytest.mark.cross_cpu
def test_the_published_test_fails_for_the_b_pick_with_its_actor_weights_one_bit_away() -> None:
    """The exact check is not merely strict on paper: moving every actor weight of B's pick by one
    float32 ulp changes its 1,000-trial test, so a wrong model (another run's, a retrained one, a
    corrupted file) cannot pass it."""
    import torch

    from tdec_policy.core.evaluate import TEST_SEED_BASE
    from tdec_policy.core.rollout import evaluate
    from tdec_policy.core.train import load_run

    folder, _, model = next(m for m in MODELS if m[0].name == "B" and m[1] == "madpg_tdec")
    run, _ = load_run(folder / model["file"])
    with torch.no_grad():
        for p in run.learner.actor.parameters():
            p.copy_(torch.nextafter(p, torch.full_like(p, torch.inf)))
    result = evaluate(run.eval_runner, model["trials"], seed_base=TEST_SEED_BASE)
    assert (result["success_rate"], result["mean_return"]) != (model["success_rate"], model["mean_return"])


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
