"""The published models load as they are, out of a fresh clone, and their manifests say what they are.

``results/published/<name>/manifest.json`` names the model to load for a world (the README's table, ``tdec models``
and these tests read it): the model file lives in the sweep that picked and tested it, and the manifest's test
numbers must be that sweep's. Every sweep's pick (``results/**/results.json``: the paper's sweeps and the
experiments) is checked against its 1,000 recorded trials (<algo>/test_trials.csv), and each committed pick
replays every 50th of them as `tdec eval` plays it, on any x86-64 CPU: acting is bit-identical across CPUs
(docs/reproducing.md, "Across machines"), so the check is to 1e-9 and a model one bit away fails it. The whole
1,000-trial tests took 11 of the suite's 42 CPU-minutes; the sample takes a fiftieth (`scripts/retest_picks.py
--all` re-runs them all). The agent node deploys each actor of the catalogue and one pick of each other learner
that exports actors (madpg, madpg_tdec, mappo, mappo_tdec).
"""

from __future__ import annotations

import array
import fnmatch
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_docs import anchors

from harness import Probe
from tdec_msgs.msg import Action, Observation
from tdec_policy.core.algos import algo_info
from tdec_policy.core.checkpoint import resolve
from tdec_policy.core.nets import load_actor
from tdec_policy.core.published import published_models
from tdec_policy.core.reproduce import TEST_TRIALS_CSV, read_trials
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_sim.ros.plumbing import TRAINING_QOS

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
SWEEPS = sorted(p.parent for p in RESULTS.rglob("results.json"))
PICKS = [(folder, algo, entry["best_model"]) for folder in SWEEPS
         for algo, entry in json.loads((folder / "results.json").read_text())["algorithms"].items()
         if entry["best_model"]]
# The screens that keep only their JSON and CSV (results/README.md) have no model file to replay.
MODELS = [pick for pick in PICKS if (pick[0] / pick[2]["file"]).is_file()]
RECORDED = [pick for pick in PICKS if (pick[0] / pick[1] / TEST_TRIALS_CSV).is_file()]
PUBLISHED = published_models(ROOT)
MAX_MODEL_BYTES = 200_000  # what a new published model may add to the repository (README, "What a clone costs")


def pick_id(pick: tuple[Path, str, dict]) -> str:
    return f"{pick[0].relative_to(RESULTS)}-{pick[1]}"


def test_every_world_publishes_a_model_and_the_paper_sweeps_their_picks() -> None:
    assert {m.world for m in PUBLISHED} == {"A", "B", "C"}, [m.name for m in PUBLISHED]
    paper = {folder.relative_to(RESULTS).as_posix(): {a for f, a, _ in MODELS if f == folder} for folder in SWEEPS
             if folder.parent.name == "paper"}
    assert set(paper) == {"paper/A", "paper/B", "paper/B_full", "paper/C"}
    assert paper["paper/A"] >= {"maq_tdec"} and paper["paper/B"] >= {"madpg_tdec"}
    assert {pick_id(p) for p in MODELS} <= {pick_id(p) for p in RECORDED}, "a committed pick without its trial record"


@pytest.mark.parametrize("model", PUBLISHED, ids=lambda m: m.name)
def test_a_manifest_names_its_sweeps_current_pick_with_that_sweeps_test(model) -> None:
    """The manifest repeats nothing its sweep does not say: the file is the sweep's pick for the learner, picked by
    the current rule over every run, and the test numbers are the sweep's, exactly."""
    results = json.loads((model.sweep_path / "results.json").read_text())
    pick = results["algorithms"][model.learner]["best_model"]
    assert (results["sim"], results["scenario"]) == (model.world, model.scenario)
    assert model.file == f"{model.sweep}/{pick['file']}" and model.model_path.is_file()
    assert pick["current"], f"{model.sweep}'s {model.learner} test is of an earlier pick"
    assert model.test.record == f"{model.sweep}/{model.learner}/{TEST_TRIALS_CSV}" and model.record_path.is_file()
    assert (model.test.trials, model.test.seed_base) == (pick["trials"], TEST_SEED_BASE)
    for key in ("success_rate", "mean_return", "std_return"):
        assert getattr(model.test, key) == pick[key], key
    assert (model.folder / model.gif).is_file() and f"--out results/published/{model.name}/{model.gif}" in model.render
    assert model.command.startswith("tdec reproduce ") and f"--out {model.sweep} " in f"{model.command} "
    guide, _, heading = model.guide.partition("#")
    assert (ROOT / guide).is_file() and (not heading or heading in anchors(ROOT / guide)), model.guide
    assert resolve(model.folder) == model.model_path  # the folder loads as its model (tdec eval, deploy, agent)
    if model.replaces is not None:
        assert (ROOT / model.replaces["file"]).is_file()


@pytest.mark.parametrize("model", PUBLISHED, ids=lambda m: m.name)
def test_a_published_model_adds_at_most_0_2_mb(model) -> None:
    size = model.model_path.stat().st_size
    assert size <= MAX_MODEL_BYTES, f"{model.file} has {size:,} bytes: publish it in the acting-only format"


def test_the_readme_table_lists_every_published_model_with_its_test() -> None:
    """The README's table of pretrained models has one row per manifest, with the manifest's numbers."""
    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("## Pretrained models"):].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if re.match(r"\| [ABC],", line)]
    named = [re.findall(r"results/published/(\w+)", row)[0] for row in rows]
    assert named == [m.name for m in PUBLISHED]
    for model, row in zip(PUBLISHED, rows, strict=True):
        row = row.replace("\u2212", "-")
        success = "n/a" if model.test.success_rate is None else f"{100 * model.test.success_rate:.1f} %"
        assert f"{success}, return {model.test.mean_return:.1f}" in row, (model.name, row)


def kept_patterns() -> list[str]:
    """The model files results/README.md keeps beside the picks (backticked globs under its "Model files")."""
    text = (RESULTS / "README.md").read_text()
    section = text[text.index("## Model files"):].split("\n## ", 1)[0]
    return [f"results/{p}" for p in re.findall(r"`([^`\s]+\.pt)`", section)]


def test_every_committed_model_file_is_a_pick_or_one_the_catalogue_keeps() -> None:
    """A model file that nothing loads or reports leaves the tree: each committed .pt under results/ is a sweep's
    pick, or matches a pattern of results/README.md's "Model files" (a model a guide measures, or an unfinished
    sweep's candidates), and each pattern still matches a file."""
    listed = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    files = [f for f in listed.stdout.split() if f.endswith(".pt")]
    picks = {(folder / model["file"]).relative_to(ROOT).as_posix() for folder, _, model in PICKS}
    patterns = kept_patterns()
    assert patterns, "results/README.md lists no kept model files"
    stray = [f for f in files if f not in picks and not any(fnmatch.fnmatchcase(f, p) for p in patterns)]
    assert not stray, f"model files no pick or catalogue entry accounts for: {stray[:10]} ({len(stray)})"
    unused = [p for p in patterns if not any(fnmatch.fnmatchcase(f, p) for f in files)]
    assert not unused, f"results/README.md keeps patterns that match no file: {unused}"


# The replayed sample: every 50th test trial, 20 of 1,000. Enough to catch any other model: one float32 ulp on
# every actor weight of B's pick moves at least half of any sample's returns (the test below), so a wrong model
# passes 20 trials with a chance below one in a million; more trials would only cost time.
SAMPLE_EVERY = 50


def trial_record(folder: Path, algo: str) -> list[dict]:
    return read_trials(folder / algo / TEST_TRIALS_CSV)


@pytest.mark.parametrize(("folder", "algo", "model"), RECORDED, ids=[pick_id(p) for p in RECORDED])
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
@pytest.mark.parametrize(("folder", "algo", "model"), MODELS, ids=[pick_id(p) for p in MODELS])
def test_a_published_best_model_replays_a_sample_of_its_test_trials(folder: Path, algo: str, model: dict) -> None:
    """Every 50th of the pick's 1,000 test trials, replayed from the committed model as tdec eval plays it,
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

    folder, algo, model = next(m for m in MODELS if m[0] == RESULTS / "paper" / "B" and m[1] == "madpg_tdec")
    run, _ = load_run(folder / model["file"])
    with torch.no_grad():
        for p in run.learner.actor.parameters():
            p.copy_(torch.nextafter(p, torch.full_like(p, torch.inf)))
    sample = trial_record(folder, algo)[::SAMPLE_EVERY]
    moved = [abs(episode_outcome(run.eval_runner, t["seed"])[0] - t["return"]) > 1e-9 * abs(t["return"])
             for t in sample]
    assert sum(moved) >= len(sample) // 2, f"only {sum(moved)} of {len(sample)} sampled trials moved"


ACTORS = [(folder, algo, model) for folder, algo, model in MODELS if algo_info(algo).exports_actors]


def deployed_actors() -> list[tuple[Path, str, dict]]:
    """The picks the agent node loads in the suite: every actor of the catalogue (results/published), and the first
    pick of each other learner that exports actors. The node's loading is one code path (``load_actor``) whose
    inputs differ only by learner (plain, sorted, with the hold term); the replays above cover every pick."""
    published = {(ROOT / m.file).resolve() for m in PUBLISHED}
    chosen = [pick for pick in ACTORS if (pick[0] / pick[2]["file"]).resolve() in published]
    learners = {algo for _, algo, _ in chosen}
    for pick in ACTORS:
        if pick[1] not in learners:
            chosen.append(pick)
            learners.add(pick[1])
    return chosen


DEPLOYED = deployed_actors()


@pytest.mark.parametrize(("folder", "algo", "model"), DEPLOYED, ids=[pick_id(p) for p in DEPLOYED])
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
