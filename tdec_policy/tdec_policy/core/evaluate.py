"""Evaluating saved runs: deterministic episodes from a checkpoint, summarised for humans and tools."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from tdec_policy.core.checkpoint import CHECKPOINT_NAME, CheckpointError, load_checkpoint
from tdec_policy.core.config import TrainConfig, from_dict
from tdec_policy.core.published import model_file
from tdec_policy.core.rollout import evaluate
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import load_run


def run_dirs(path: str | Path) -> list[Path]:
    """The runs at ``path``: itself if it is a checkpoint file (checkpoint.pt, best.pt) or holds one, else its
    ``seed_*``."""
    path = model_file(path)  # a published folder: its model
    if (path / CHECKPOINT_NAME).is_file() or path.is_file():
        return [path]
    runs = sorted(p for p in path.glob("seed_*") if (p / CHECKPOINT_NAME).is_file())
    if not runs:
        raise CheckpointError(f"{path} holds no {CHECKPOINT_NAME} and no seed_*/{CHECKPOINT_NAME}")
    return runs


def evaluate_checkpoint(path: str | Path, episodes: int, seed_base: int = TEST_SEED_BASE,
                        env_kwargs: dict[str, Any] | None = None, per_episode: bool = False) -> dict[str, Any]:
    """Deterministic evaluation of the run(s) at ``path`` on episode seeds ``seed_base + j``; several
    runs are pooled. ``env_kwargs`` override the runs' own scenario arguments (e.g. ``{"drive":
    "differential"}``: a policy trained on holonomic robots driving unicycles); the observation and
    action spaces must stay those the policy was trained on.

    Returns ``success_rate`` (None when the env reports no success), ``mean_return`` and
    ``task_returns`` (per task, summed over agents and steps, averaged over episodes), the
    run identity and a per-seed breakdown; ``per_episode`` adds each run's episode returns and successes.
    """
    per_run = []
    meta: dict[str, Any] = {}
    for run_dir in run_dirs(path):
        run, ckpt = load_run(run_dir, overrides=with_env_kwargs(run_dir, env_kwargs) if env_kwargs else None)
        meta = {**ckpt["meta"], "task_names": list(run.eval_runner.task_names)}  # a mix of teams: kinds of sub-task
        stats = evaluate(run.eval_runner, episodes, seed_base=seed_base, per_episode=per_episode)
        per_run.append({"run": str(run_dir), "seed": run.train_cfg.seed, "episode": run.episode, **stats})
    rates = [r["success_rate"] for r in per_run]
    return {
        "scenario": meta["scenario"],
        "algo": meta["algo"],
        "episodes": episodes * len(per_run),
        "seeds": [r["seed"] for r in per_run],
        "success_rate": None if any(x is None for x in rates) else float(np.mean(rates)),
        "mean_return": float(np.mean([r["mean_return"] for r in per_run])),
        "std_return": float(np.mean([r["std_return"] for r in per_run])),
        "task_returns": np.mean([r["task_returns"] for r in per_run], axis=0).tolist(),
        "task_names": meta["task_names"],
        "trained_episodes": [r["episode"] for r in per_run],
        "runs": per_run,
    }


def with_env_kwargs(run_dir: Path, env_kwargs: dict[str, Any]) -> TrainConfig:
    """The run's saved TrainConfig with ``env_kwargs`` merged over its own: that one world, not the run's mix of
    teams (``env_mix``) if it had one."""
    cfg = from_dict(TrainConfig, load_checkpoint(run_dir)["meta"]["train_config"])
    merged = {**(json.loads(cfg.env_kwargs) if cfg.env_kwargs else {}), **env_kwargs}
    return dataclasses.replace(cfg, env_kwargs=json.dumps(merged), env_mix="")


def format_table(result: dict[str, Any]) -> str:
    """A plain-text summary table of :func:`evaluate_checkpoint`'s result."""
    rows = [
        ("scenario", result["scenario"]),
        ("algorithm", result["algo"]),
        ("seeds", ", ".join(str(s) for s in result["seeds"])),
        ("episodes", str(result["episodes"])),
        ("success rate", "n/a" if result["success_rate"] is None else f"{100 * result['success_rate']:.1f} %"),
        ("mean return", f"{result['mean_return']:.3f} (std {result['std_return']:.3f})"),
    ]
    rows += [(f"  {name}", f"{x:.3f}") for name, x in zip(result["task_names"], result["task_returns"], strict=True)]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
