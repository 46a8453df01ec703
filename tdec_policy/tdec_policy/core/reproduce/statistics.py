"""The numbers over runs: bootstrap intervals, each run's late score, and the tests behind every verdict on
the paper's claims (Mann-Whitney U and Welch's t; Wilcoxon for a stall)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tdec_policy.core.reproduce.folder import SUMMARY, Sweep, eval_rows, read_json


def bootstrap_ci(values: list[float | None], resamples: int = 10_000, seed: int = 0) -> dict[str, Any] | None:
    """Mean and 95 % percentile-bootstrap interval of the mean over runs (None if a value is missing)."""
    if not values or any(v is None for v in values):
        return None
    x = np.asarray(values, np.float64)
    means = x[np.random.default_rng(seed).integers(0, len(x), (resamples, len(x)))].mean(1)
    lo, hi = np.quantile(means, [0.025, 0.975]) if len(x) > 1 else (x[0], x[0])
    return {"mean": float(x.mean()), "ci95": [float(lo), float(hi)], "n": len(x)}


# A run's score for the paper's claims: the mean of its evaluations over the last LATE_FRACTION of its
# episodes (several evaluations of 10 trials each, so less noisy than the last one alone).
LATE_FRACTION = 0.1

ALPHA = 0.05  # significance level of every verdict


def finished_algorithms(sweep: Sweep) -> list[str]:
    """The sweep's algorithms first, then any other algorithm folder holding a finished run."""
    found = sorted(p.parent.parent.name for p in sweep.out.glob(f"*/seed_*/{SUMMARY}"))
    return [a for a in dict.fromkeys([*sweep.algos, *found]) if a in found]


def finished_runs(sweep: Sweep, algo: str) -> list[dict[str, Any]]:
    """summary.json of every finished run of ``algo`` in the sweep folder, by seed."""
    runs = [read_json(p) for p in (sweep.out / algo).glob(f"seed_*/{SUMMARY}")]
    return sorted(runs, key=lambda r: r["seed"])


def window_mean(run_dir: Path, key: str, after: float, upto: float) -> float:
    """Mean of ``key`` over the run's evaluations at episodes in (after, upto]."""
    values = [float(r[key]) for r in eval_rows(run_dir) if after < int(r["episode"]) <= upto]
    if not values:
        raise ValueError(f"{run_dir}: no evaluation in episodes ({after:g}, {upto:g}]")
    return float(np.mean(values))


def score_key(sim: str) -> str:
    """What a claim compares: success on A (Table II), the team return on B and C (Figs. 7-8, 10-11)."""
    return "success_rate" if sim == "A" else "mean_return"


def late_score(sweep: Sweep, run: dict[str, Any]) -> float:
    episodes = run["episodes"]
    return window_mean(sweep.run_dir(run["algo"], run["seed"]), score_key(sweep.sim),
                       (1 - LATE_FRACTION) * episodes, episodes)


def compare(better: list[float], worse: list[float]) -> dict[str, Any]:
    """Is ``better`` above ``worse``? Two-sided Mann-Whitney U and Welch's t over runs, and a verdict."""
    from scipy import stats

    x, y = np.asarray(better, np.float64), np.asarray(worse, np.float64)
    out: dict[str, Any] = {"n": [len(x), len(y)], "mean": [float(x.mean()), float(y.mean())],
                           "difference": float(x.mean() - y.mean()), "mann_whitney_p": None, "welch_p": None}
    if len(x) < 2 or len(y) < 2:
        out["verdict"] = "undecided (fewer than 2 runs)"
        return out
    if np.ptp(np.concatenate([x, y])) == 0.0:  # every run scores the same: no test can tell them apart
        out["mann_whitney_p"] = out["welch_p"] = 1.0
    else:
        out["mann_whitney_p"] = float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)
        welch = stats.ttest_ind(x, y, equal_var=False).pvalue
        out["welch_p"] = None if np.isnan(welch) else float(welch)
    if out["mann_whitney_p"] >= ALPHA:
        out["verdict"] = "undecided at this budget"
    else:
        out["verdict"] = "holds" if out["difference"] > 0 else "does not hold (the opposite is significant)"
    return out


def stall(sweep: Sweep, algo: str, after: int) -> dict[str, Any]:
    """Does ``algo`` stop improving after ``after`` episodes? One-sided Wilcoxon signed-rank over runs.

    Per run: the mean evaluation over the late window minus the mean over the 1,000 episodes up to
    ``after``. Significant improvement: the claim does not hold; no improvement on average and none
    significant: it holds; a non-significant average improvement: undecided.
    """
    from scipy import stats

    runs = finished_runs(sweep, algo)
    key = score_key(sweep.sim)
    out: dict[str, Any] = {"algo": algo, "after": after, "n": len(runs), "wilcoxon_p": None}
    if not runs or runs[0]["episodes"] * (1 - LATE_FRACTION) <= after:
        out["verdict"] = f"undecided: runs end before {after:,} episodes plus a late window"
        return out
    deltas = [late_score(sweep, r) - window_mean(sweep.run_dir(algo, r["seed"]), key, after - 1000, after)
              for r in runs]
    out["change"] = bootstrap_ci(deltas)
    if len(deltas) < 2:
        out["verdict"] = "undecided (fewer than 2 runs)"
        return out
    out["wilcoxon_p"] = float(stats.wilcoxon(deltas, alternative="greater").pvalue) if any(deltas) else 1.0
    if out["wilcoxon_p"] < ALPHA:
        out["verdict"] = "does not hold (it keeps improving)"
    else:
        out["verdict"] = "holds" if np.mean(deltas) <= 0 else "undecided at this budget"
    return out
