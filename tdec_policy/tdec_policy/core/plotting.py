"""Learning curves like the paper's Figs. 4, 7 and 10: holistic and per-task team return (and success rate).

Each input directory is a run (``eval.csv``) or a directory of ``seed_*`` runs. Runs are grouped
by algorithm (from their checkpoint, else the directory name); each group is drawn as its mean
over seeds with a 95 % confidence band (normal approximation, mean +- 1.96 standard errors) on
the episodes that all its seeds evaluated.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tdec_policy.core.checkpoint import CHECKPOINT_NAME, CheckpointError, load_checkpoint
from tdec_policy.core.errors import UserError


class NoCurveError(UserError, FileNotFoundError):
    """A path given to ``tdec plot`` that holds no learning curve."""


def _runs(path: Path) -> list[Path]:
    if (path / "eval.csv").is_file():
        return [path]
    runs = sorted(p for p in path.glob("seed_*") if (p / "eval.csv").is_file())
    if not runs:
        raise NoCurveError(f"{path} has no eval.csv and no seed_*/eval.csv")
    return runs


def _label(run: Path) -> str:
    try:
        return str(load_checkpoint(run / CHECKPOINT_NAME)["meta"]["algo"])
    except CheckpointError:
        return run.parent.name if run.name.startswith("seed_") else run.name


def read_eval(run: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(episodes, {"return": ..., "task_<name>": ..., "success_rate": ...}) from a run's eval.csv.

    ``success_rate`` only where the env reports success.
    """
    with (run / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{run / 'eval.csv'} has no evaluations yet")
    episodes = np.array([int(r["episode"]) for r in rows])
    series = {"return": np.array([float(r["mean_return"]) for r in rows])}
    for key in rows[0]:
        if key.startswith("task_"):
            series[key] = np.array([float(r[key]) for r in rows])
    if all(r.get("success_rate") for r in rows):
        series["success_rate"] = np.array([float(r["success_rate"]) for r in rows])
    return episodes, series


def plot_episode_returns(csv_path: str | Path, png_path: str | Path, title: str,
                         references: Sequence[tuple[str, float]] = ()) -> Path | None:
    """Per-task and holistic return per training episode (sum over robots), raw and smoothed; ``references``
    ((label, return) pairs: the controller, random actions, standing still) as horizontal lines on the holistic
    panel, so that a curve reads against them.

    ``csv_path`` has columns episode, steps, holistic_return, one per task, then success (the
    ``episodes.csv`` of ``tdec graph``). Returns the PNG, or None when there is no episode yet. With a
    ``fleet`` column (several fleets, each numbering its own episodes) episodes are plotted in the
    order they arrived.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    columns = list(rows[0])
    tasks = columns[3:columns.index("success")]
    several = "fleet" in columns
    episodes = np.arange(len(rows)) if several else np.array([int(r["episode"]) for r in rows])
    window = max(1, len(rows) // 20)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, names in ((axes[0], ["holistic_return"]), (axes[1], tasks)):
        for name in names:
            values = np.array([float(r[name]) for r in rows])
            smooth = np.convolve(values, np.ones(window) / window, mode="valid")
            ax.plot(episodes, values, alpha=0.2)
            ax.plot(episodes[window - 1:], smooth, label=name, color=ax.lines[-1].get_color())
        ax.set_xlabel("episode (every fleet's, in order of arrival)" if several else "episode")
        ax.set_ylabel("return (sum over robots)")
        ax.legend()
        ax.grid(alpha=0.3)
    for i, (label, value) in enumerate(references):
        axes[0].axhline(value, color="black", linestyle=("--", ":", "-.")[i % 3], linewidth=1,
                        label=f"{label} ({value:.0f})")
    if references:
        axes[0].legend(fontsize=8)
    axes[0].set_title("holistic task")
    axes[1].set_title("sub-tasks")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)


def curves(paths: list[str | Path], labels: list[str] | None = None,
           ) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]]:
    """{label: {series: (episodes, mean, half-width of the 95 % band, seeds)}}; the label of each
    path's runs is ``labels[i]`` if given, else their algorithm."""
    if labels is not None and len(labels) != len(paths):
        raise ValueError(f"{len(labels)} labels for {len(paths)} directories")
    grouped: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = defaultdict(list)
    for i, p in enumerate(paths):
        for run in _runs(Path(p)):
            grouped[labels[i] if labels else _label(run)].append(read_eval(run))
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]] = {}
    for label, runs in grouped.items():
        common = set(runs[0][0].tolist())
        for eps, _ in runs[1:]:
            common &= set(eps.tolist())
        episodes = np.array(sorted(common))
        out[label] = {}
        for key in runs[0][1]:
            stack = np.stack([s[key][np.isin(eps, episodes)] for eps, s in runs if key in s])
            mean = stack.mean(0)
            half = 1.96 * stack.std(0, ddof=1) / np.sqrt(len(stack)) if len(stack) > 1 else np.zeros_like(mean)
            out[label][key] = (episodes, mean, half, len(stack))
    return out


def plot(paths: list[str | Path], out: str | Path, title: str = "", labels: list[str] | None = None) -> Path:
    """Draw holistic + per-task panels for all algorithms (or ``labels``, one per path) into one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = curves(paths, labels)
    tasks = sorted({k for series in data.values() for k in series if k.startswith("task_")})
    keys = ["return", *tasks] + (["success_rate"] if any("success_rate" in s for s in data.values()) else [])
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        for label, series in sorted(data.items()):
            if key not in series:
                continue
            episodes, mean, half, seeds = series[key]
            (line,) = ax.plot(episodes, mean, label=f"{label} ({seeds} seeds)")
            low, high = mean - half, mean + half
            if key == "success_rate":  # a rate's interval ends at 0 and 1 (a t-interval over few runs does not)
                low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
            ax.fill_between(episodes, low, high, color=line.get_color(), alpha=0.2)
        ax.set_title({"return": "holistic task", "success_rate": "success rate"}.get(key, key.removeprefix("task_")))
        ax.set_xlabel("episode")
        ax.set_ylabel("success rate" if key == "success_rate" else "team return")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
