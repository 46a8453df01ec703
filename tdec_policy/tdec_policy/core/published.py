"""The published models: one folder per model under ``results/published/``, each with a ``manifest.json``.

A manifest says which model to load for a world and what it is: its world and learner, the model file (inside
the sweep that picked and tested it, which stays whole so that ``tdec reproduce`` resumes and reports it), its
test over the test seeds (success, mean return and std over ``trials``, and the trial record), the command that
made it, the commit that wrote the file, and the published model it replaced. ``tdec models`` lists them, a
published folder loads as its model (``tdec eval results/published/B_navigation``, ``-p
checkpoint:=results/published/B_navigation``: :func:`model_file`, which ``checkpoint.resolve`` follows), and
``tests/test_published_models.py`` checks every manifest against its sweep's test and its README row.

Paths in a manifest are relative to the repository root (the folder that holds ``results/``), as a user types
them there. This module reads JSON only (no torch; of tdec only ``errors``), so the checkpoint loader may import it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tdec_policy.core.errors import UserError

MANIFEST = "manifest.json"
PUBLISHED = Path("results") / "published"  # from the repository root
FIELDS = ("name", "title", "world", "scenario", "robots", "learner", "file", "sweep", "test", "command",
          "commit", "replaces", "gif", "render", "guide")
TEST_FIELDS = ("trials", "seed_base", "success_rate", "mean_return", "std_return", "record")


class ManifestError(UserError, ValueError):
    """A manifest that is missing, unreadable or incomplete."""


@dataclass(frozen=True)
class ModelTest:
    """A published model's test: ``trials`` episodes on seeds ``seed_base + j``, as ``tdec eval`` plays them."""

    trials: int
    seed_base: int
    success_rate: float | None
    mean_return: float
    std_return: float
    record: str  # the trial record (seed, return, success per trial), repository-relative


@dataclass(frozen=True)
class PublishedModel:
    """One ``results/published/<name>/manifest.json``; ``folder`` is where it was read."""

    folder: Path
    name: str
    title: str
    world: str  # the paper's simulation: A, B or C
    scenario: str
    robots: int
    learner: str
    file: str  # the model, repository-relative
    sweep: str  # the sweep that picked and tested it, repository-relative
    test: ModelTest
    command: str  # the command that trained, picked and tested it
    commit: str  # the commit that wrote the model file as it is
    replaces: dict[str, Any] | None  # the published model this one replaced: name or file, and its test
    gif: str  # in the folder
    render: str  # the command that drew the GIF
    guide: str  # the results guide's section, repository-relative

    @property
    def root(self) -> Path:
        """The repository root: results/published/<name>/ is three levels below it."""
        return self.folder.resolve().parents[2]

    @property
    def model_path(self) -> Path:
        return self.root / self.file

    @property
    def record_path(self) -> Path:
        return self.root / self.test.record

    @property
    def sweep_path(self) -> Path:
        return self.root / self.sweep


def read_manifest(folder: str | Path) -> PublishedModel:
    """The manifest of the published folder ``folder`` (``results/published/<name>``)."""
    folder = Path(folder)
    path = folder / MANIFEST
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: {exc}") from None
    missing = [k for k in FIELDS if k not in data] + [f"test.{k}" for k in TEST_FIELDS if k not in data.get("test", {})]
    if missing:
        raise ManifestError(f"{path} lacks {', '.join(missing)}")
    if data["name"] != folder.resolve().name:
        raise ManifestError(f"{path} names {data['name']!r}, its folder is {folder.resolve().name!r}")
    fields = {k: data[k] for k in FIELDS if k != "test"}
    return PublishedModel(folder=folder, test=ModelTest(**{k: data["test"][k] for k in TEST_FIELDS}), **fields)


def published_models(root: str | Path = ".") -> list[PublishedModel]:
    """Every published model under ``root``/results/published, by name."""
    base = Path(root) / PUBLISHED
    return [read_manifest(p.parent) for p in sorted(base.glob(f"*/{MANIFEST}"))]


def is_published_folder(path: str | Path) -> bool:
    return (Path(path) / MANIFEST).is_file()


def model_file(path: str | Path) -> Path:
    """The model a published folder names; any other path as it is."""
    return read_manifest(path).model_path if is_published_folder(path) else Path(path)
