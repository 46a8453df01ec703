"""What a sweep is, and its folder on the driver: the definition, each run's state and summary, and the
journaled commit that writes a slice's files into a run all or nothing."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tdec_policy.core.config import AlgoConfig, TrainConfig, apply_overrides, paper_defaults
from tdec_policy.core.errors import UserError
from tdec_policy.core.reproduce.paper import SELECT_TRIALS, SIMS, TEST_TRIALS


@dataclass
class Sweep:
    """A sweep's definition: simulation, algorithms, runs per algorithm, budget fraction, overrides."""

    sim: str
    algos: list[str]
    runs: int
    budget: float
    out: Path
    overrides: dict[str, str] = field(default_factory=dict)
    test_trials: int = TEST_TRIALS
    slices: int = 10
    select_trials: int = SELECT_TRIALS
    select_final: bool = False  # every run's final model is a selection candidate, not only on a tie

    @property
    def scenario(self) -> str:
        return SIMS[self.sim]

    @property
    def paper_episodes(self) -> int:
        return paper_defaults(self.scenario)[0].episodes

    @property
    def episodes(self) -> int:
        return max(1, round(self.budget * self.paper_episodes))

    def budget_text(self) -> str:
        return (f"budget {self.budget:g} of the paper's {self.paper_episodes:,} episodes = {self.episodes:,} "
                f"episodes per run")

    def configs(self, algo: str, seed: int) -> tuple[TrainConfig, AlgoConfig]:
        """The paper's defaults for the simulation, then ``overrides``; the episodes are the budget's."""
        train_cfg, algo_cfg = apply_overrides(*paper_defaults(self.scenario), self.overrides)
        train_cfg.algo, train_cfg.seed, train_cfg.episodes = algo, seed, self.episodes
        train_cfg.progress = train_cfg.tensorboard = False
        return train_cfg, algo_cfg

    def slice_episodes(self) -> int:
        """Episodes per slice: about 1/slices of a run, a multiple of the evaluation interval."""
        interval = max(self.configs(self.algos[0], 1)[0].eval_interval, 1)
        return interval * max(1, math.ceil(self.episodes / max(self.slices, 1) / interval))

    def run_dir(self, algo: str, seed: int) -> Path:
        return self.out / algo / f"seed_{seed}"

    def identity(self) -> dict[str, Any]:
        return {"sim": self.sim, "scenario": self.scenario, "budget": self.budget, "episodes": self.episodes,
                "overrides": self.overrides}


SHIPPED = ("checkpoint.pt", "replay.pt", "best.pt", "best.json", "train.csv", "eval.csv")  # to and from a slice

SLICES, SUMMARY, SELECTION, INCOMING = "slices.json", "summary.json", "selection.json", ".incoming"
TEST_TRIALS_CSV = "test_trials.csv"  # <algo>/: each test trial's seed, holistic return and success


def write_trials(path: Path, trials: list[dict[str, Any]]) -> None:
    """A test's trial record as CSV (returns in full precision: ``repr`` round-trips a float), atomically."""
    lines = ["seed,return,success"] + [
        f"{t['seed']},{t['return']!r},{'' if t['success'] is None else int(t['success'])}" for t in trials]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def read_trials(path: Path) -> list[dict[str, Any]]:
    """:func:`write_trials`' record back: seed (int), return (float), success (bool, or None)."""
    with path.open(newline="") as f:
        return [{"seed": int(row["seed"]), "return": float(row["return"]),
                 "success": None if row["success"] == "" else row["success"] == "1"} for row in csv.DictReader(f)]


def read_files(run_dir: Path) -> dict[str, bytes]:
    """The files a slice continues from."""
    return {name: (run_dir / name).read_bytes() for name in SHIPPED if (run_dir / name).is_file()}


def commit(run_dir: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` into ``run_dir`` all or nothing: staged in .incoming/, marked complete, then moved."""
    incoming = run_dir / INCOMING
    shutil.rmtree(incoming, ignore_errors=True)
    incoming.mkdir(parents=True)
    for name, data in files.items():
        (incoming / name).write_bytes(data)
    (incoming / "COMPLETE").touch()
    finish_commit(run_dir)


def finish_commit(run_dir: Path) -> None:
    """Complete a commit that was marked complete (after a crash too); discard one that was not."""
    incoming = run_dir / INCOMING
    if not (incoming / "COMPLETE").is_file():
        shutil.rmtree(incoming, ignore_errors=True)
        return
    for path in incoming.iterdir():
        if path.name != "COMPLETE":
            os.replace(path, run_dir / path.name)
    (incoming / "COMPLETE").unlink()
    incoming.rmdir()


def write_json(path: Path, data: Any) -> None:
    """Atomic write; the temporary is named after this process because serial drivers of distinct
    algorithms share an output folder (and its ``sweep.json``)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def read_json(path: Path, default: Any = None) -> Any:
    return json.loads(path.read_text()) if path.is_file() else default


def eval_rows(run_dir: Path, name: str = "eval.csv") -> list[dict[str, str]]:
    """A run's eval.csv (or train.csv) rows without their wall_time (not a result), for comparisons."""
    with io.StringIO((run_dir / name).read_text()) as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


def check_identity(sweep: Sweep) -> None:
    """A sweep directory holds one sweep: the same simulation, budget and overrides on every resume."""
    saved = read_json(sweep.out / "sweep.json")
    if saved is not None and saved != sweep.identity():
        raise UserError(f"{sweep.out} holds another sweep ({saved}); this one is {sweep.identity()}. "
                        "Choose another --out.")


def record_identity(sweep: Sweep) -> None:
    """Write sweep.json, which :func:`check_identity` compares every later invocation with."""
    sweep.out.mkdir(parents=True, exist_ok=True)
    write_json(sweep.out / "sweep.json", sweep.identity())


@dataclass
class RunState:
    """Where one run stands on the driver's disk."""

    algo: str
    seed: int
    slices: list[dict[str, Any]]
    finished: bool

    @property
    def episode(self) -> int:
        return int(self.slices[-1]["result"]["episode"]) if self.slices else 0


def run_states(sweep: Sweep) -> list[RunState]:
    """Every run of the sweep, as far as it got (completing an interrupted commit first)."""
    states = []
    for algo in sweep.algos:
        for seed in range(1, sweep.runs + 1):
            run_dir = sweep.run_dir(algo, seed)
            if run_dir.is_dir():
                finish_commit(run_dir)
            states.append(RunState(algo, seed, read_json(run_dir / SLICES, []), (run_dir / SUMMARY).is_file()))
    return states


def run_summary(sweep: Sweep, state: RunState) -> dict[str, Any]:
    """summary.json of a finished run: final and best evaluation, steps and cost."""
    last = state.slices[-1]["result"]
    return {
        "algo": state.algo, "seed": state.seed, "sim": sweep.sim, "scenario": sweep.scenario, "budget": sweep.budget,
        "episodes": sweep.episodes, "paper_episodes": sweep.paper_episodes, "env_steps": last["env_steps"],
        "final": {k: last[k] for k in ("episode", "success_rate", "mean_return", "task_returns")},
        "best": last["best"],
        "slices": len(state.slices),
        "cpu_seconds": sum(s["cpu_seconds"] for s in state.slices),
        "wall_seconds": sum(s["wall_seconds"] for s in state.slices),
        "hosts": sorted({s["host"] for s in state.slices}),
    }
