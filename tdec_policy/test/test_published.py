"""The published-model manifests: read, listed by `tdec models`, and followed wherever a checkpoint is loaded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tdec_policy.cli import main
from tdec_policy.core.checkpoint import CHECKPOINT_NAME, resolve
from tdec_policy.core.evaluate import run_dirs
from tdec_policy.core.published import FIELDS, ManifestError, published_models, read_manifest

REPO = Path(__file__).resolve().parents[2]


def write_published(root: Path, name: str = "B_demo", **changes: object) -> Path:
    """A repository at ``root`` with one run and one published folder naming its checkpoint."""
    (root / "results" / "sweep" / "algo" / "seed_1").mkdir(parents=True)
    (root / "results" / "sweep" / "algo" / "seed_1" / CHECKPOINT_NAME).write_bytes(b"")
    manifest = {
        "name": name, "title": "a demo", "world": "B", "scenario": "navigation", "robots": 3, "learner": "mappo_tdec",
        "file": "results/sweep/algo/seed_1/checkpoint.pt", "sweep": "results/sweep",
        "test": {"trials": 1000, "seed_base": 20000000, "success_rate": 0.5, "mean_return": -1.0, "std_return": 1.0,
                 "record": "results/sweep/algo/test_trials.csv"},
        "command": "tdec reproduce --out results/sweep", "commit": "0000000", "replaces": None, "gif": "episode.gif",
        "render": "tdec render ...", "guide": "docs/results_B.md", **changes}
    folder = root / "results" / "published" / name
    folder.mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def test_a_published_folder_loads_as_the_model_its_manifest_names(tmp_path: Path) -> None:
    folder = write_published(tmp_path)
    model = read_manifest(folder)
    model_path = tmp_path / "results/sweep/algo/seed_1/checkpoint.pt"
    assert (model.world, model.learner, model.test.trials) == ("B", "mappo_tdec", 1000)
    assert model.model_path == model_path.resolve() and model.root == tmp_path.resolve()
    assert resolve(folder) == model_path.resolve()  # what tdec eval, render, the agent and deploy nodes load
    assert run_dirs(folder) == [model_path.resolve()]
    assert resolve(tmp_path / "results/sweep/algo/seed_1") == tmp_path / "results/sweep/algo/seed_1" / CHECKPOINT_NAME
    assert [m.name for m in published_models(tmp_path)] == ["B_demo"]


def test_a_manifest_without_a_field_or_under_another_name_is_refused(tmp_path: Path) -> None:
    folder = write_published(tmp_path, name="B_demo", commit=None)
    data = json.loads((folder / "manifest.json").read_text())
    del data["commit"]
    (folder / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(ManifestError, match="lacks commit"):
        read_manifest(folder)
    data["commit"], data["name"] = "0000000", "B_other"
    (folder / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(ManifestError, match="its folder is 'B_demo'"):
        read_manifest(folder)
    assert "commit" in FIELDS


def test_tdec_models_lists_the_repositorys_published_models(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["models", "--root", str(REPO)]) == 0
    out = capsys.readouterr().out
    for name in ("A_treasure_hunt", "B_navigation", "C_moving_targets"):
        assert f"\n{name} " in out
    assert main(["models", "--root", str(REPO), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [json.loads(line)["name"] for line in lines] == [m.name for m in published_models(REPO)]


def test_tdec_models_says_where_it_looked_when_there_are_none(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["models", "--root", str(tmp_path)]) == 2
    assert "no results/published/*/manifest.json under" in capsys.readouterr().err
