"""The sweep's outputs: results.json (every number), results.md (beside the paper's) and curves.png."""

from __future__ import annotations

from typing import Any

from tdec_policy.core.reproduce.cost import format_cost
from tdec_policy.core.reproduce.folder import Sweep, read_json, write_json
from tdec_policy.core.reproduce.paper import PAPER_CLAIMS, PAPER_RANKING, PAPER_RUNS, PAPER_STALLS, PAPER_SUCCESS_A
from tdec_policy.core.reproduce.selection import selection_score, test_is_current
from tdec_policy.core.reproduce.statistics import (
    ALPHA,
    LATE_FRACTION,
    bootstrap_ci,
    compare,
    finished_algorithms,
    finished_runs,
    late_score,
    score_key,
    stall,
)


def results(sweep: Sweep, cost: dict[str, Any] | None) -> dict[str, Any]:
    """results.json: every algorithm with finished runs in the folder, its scores over runs, its best
    model's test (when all its runs are finished), and a verdict on each of the paper's claims."""
    algos, task_names = {}, None
    for algo in finished_algorithms(sweep):
        runs = finished_runs(sweep, algo)
        test = read_json(sweep.out / algo / "test.json")
        model = None
        if test is not None:
            t = test["result"]
            task_names = t["task_names"]
            model = {"seed": test["seed"], "episode": test["best"]["episode"],
                     "file": f"{algo}/seed_{test['seed']}/{test.get('file', 'best.pt')}", "trials": test["trials"],
                     "picked_on_trials": test.get("select_trials", 0),
                     "final_models_scored": test.get("select_final", False),
                     "current": test_is_current(sweep, algo, [r["seed"] for r in runs], test),
                     **{k: t[k] for k in ("success_rate", "mean_return", "std_return", "task_returns")}}
        late = [late_score(sweep, r) for r in runs]
        algos[algo] = {
            "runs": [{"seed": r["seed"], "final": r["final"], "best": r["best"], "late": v,
                      "selection": selection_score(sweep, algo, r["seed"])}
                     for r, v in zip(runs, late, strict=True)],
            "episodes": sorted({r["episodes"] for r in runs}),
            "final_success": bootstrap_ci([r["final"]["success_rate"] for r in runs]),
            "final_return": bootstrap_ci([r["final"]["mean_return"] for r in runs]),
            "best_success": bootstrap_ci([r["best"]["success_rate"] for r in runs]),
            "best_return": bootstrap_ci([r["best"]["mean_return"] for r in runs]),
            "late_score": bootstrap_ci(late),
            "best_model": model,
            "paper_success": PAPER_SUCCESS_A.get(algo) if sweep.sim == "A" else None,
        }
    claims = [{"better": b, "worse": w, **compare([r["late"] for r in algos[b]["runs"]],
                                                    [r["late"] for r in algos[w]["runs"]])}
              for b, w in PAPER_CLAIMS.get(sweep.sim, []) if b in algos and w in algos]
    stalls = [stall(sweep, a, after) for a, after in PAPER_STALLS.get(sweep.sim, []) if a in algos]
    return {"sim": sweep.sim, "scenario": sweep.scenario, "budget": sweep.budget, "episodes": sweep.episodes,
            "paper_episodes": sweep.paper_episodes, "paper_runs": PAPER_RUNS,
            "test_trials": sweep.test_trials, "overrides": sweep.overrides, "task_names": task_names,
            "score": score_key(sweep.sim), "late_fraction": LATE_FRACTION, "algorithms": algos,
            "claims": claims, "stalls": stalls, "cost": cost,
            # what the finished runs took to train (their summary.json), whatever invocation trained them
            "train_cpu_hours": {algo: sum(r["cpu_seconds"] for r in finished_runs(sweep, algo)) / 3600
                                for algo in algos}}


def _pct(ci: dict[str, Any] | None) -> str:
    if ci is None:
        return "n/a"
    lo, hi = ci["ci95"]
    return f"{100 * ci['mean']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _num(ci: dict[str, Any] | None) -> str:
    if ci is None:
        return "n/a"
    lo, hi = ci["ci95"]
    return f"{ci['mean']:.2f} [{lo:.2f}, {hi:.2f}]"


def _p(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def results_markdown(res: dict[str, Any]) -> str:
    """results.md: each figure beside the paper's (Table II on A; the paper's ranking on B and C)."""
    sim, algos = res["sim"], res["algorithms"]
    success_score = res["score"] == "success_rate"
    lines = [
        f"# Simulation {sim} ({res['scenario']}): `tdec reproduce` at budget {res['budget']:g}",
        "",
        f"Budget fraction **{res['budget']:g}** of the paper's {res['paper_episodes']:,} episodes: "
        f"{res['episodes']:,} episodes per run (the paper: {res['paper_runs']} runs of {res['paper_episodes']:,} per "
        f"algorithm; runs here: the column n). Evaluations on the paper's schedule (10 deterministic trials on fixed "
        f"seeds); each run keeps its best model, and one of them is picked (below) and tested over "
        f"{res['test_trials']:,} trials on seeds of their own. Intervals: 95 % bootstrap "
        f"over runs." + (f" Overrides: {res['overrides']}." if res["overrides"] else ""),
        "",
        "| algorithm | n | best model: success % | " + ("paper (Table II) success % | " if sim == "A" else "")
        + "best model: mean return | final success % | final return | best eval success % | best eval return |",
        "|---|---|---|" + ("---|" if sim == "A" else "") + "---|---|---|---|---|",
    ]
    for algo, a in algos.items():
        model = a["best_model"]
        if model is None:
            success = ret = "(test when all runs are done)"
        else:
            success = "n/a" if model["success_rate"] is None else f"{100 * model['success_rate']:.1f}"
            ret = f"{model['mean_return']:.2f}"
        paper = ("n/a" if a["paper_success"] is None else f"{a['paper_success']:.1f}") + " | " if sim == "A" else ""
        lines.append(f"| {algo} | {len(a['runs'])} | {success} | {paper}{ret} | {_pct(a['final_success'])} | "
                     f"{_num(a['final_return'])} | {_pct(a['best_success'])} | {_num(a['best_return'])} |")
    for algo, a in algos.items():
        model = a["best_model"]
        if model is None:
            continue
        if not model["current"]:
            lines += ["", f"{algo}: the test is of an earlier pick; run the sweep again to score and test anew."]
            continue
        if model["picked_on_trials"] == 0:
            lines += ["", f"{algo}: picked seed {model['seed']}'s best model (episode {model['episode']:,}) by the "
                      "best 10-trial evaluation (--select-trials 0; lowest seed on ties)."]
            continue
        scored = [(r["seed"], r["selection"]) for r in a["runs"] if r["selection"] is not None]
        trials = model["picked_on_trials"]

        def kind(sel: dict[str, Any]) -> str:
            return "final model" if sel["file"] == "checkpoint.pt" else "best.pt"

        final_rule = ("(--select-final)" if model["final_models_scored"]
                      else "where the final evaluation ties the best one")
        scores = "; ".join(f"seed {seed} ({kind(sel)}, episode {sel['episode']:,}) "
                           + ("" if sel["success_rate"] is None else f"{100 * sel['success_rate']:.1f} %, ")
                           + f"{sel['mean_return']:.2f}" for seed, sel in scored)
        lines += ["", f"{algo}: picked seed {model['seed']}'s model of episode {model['episode']:,} "
                  f"(`{model['file']}`). Each run's candidates, its best model and its final model "
                  + final_rule + f", over {trials:,} selection trials (the best mean return among those "
                  f"whose success rate, where the world reports one, is not significantly below the highest: "
                  f"Fisher's exact test at {ALPHA:g}), the run's best candidate shown: {scores}."]
    tested = [name for name in algos if algos[name]["best_model"] is not None]
    ranked = sorted(tested, key=lambda name: -algos[name]["best_model"]["mean_return"])
    if ranked:
        lines += ["", f"Ranking here by the best models' mean return over {res['test_trials']:,} trials: "
                  + " > ".join(f"{name} ({algos[name]['best_model']['mean_return']:.2f})" for name in ranked) + "."]
    if sim in PAPER_RANKING:
        tiers = " > ".join(", ".join(tier) for tier in PAPER_RANKING[sim])
        lines += ["", f"The paper's ranking (its text; the figures give no numbers): {tiers}."]
    if res["claims"] or res["stalls"]:
        unit = "success %" if success_score else "return"
        scale = 100.0 if success_score else 1.0
        lines += ["", f"Each claim is tested over runs on each run's late score: the mean {unit} of its evaluations "
                  f"in the last {100 * res['late_fraction']:g} % of its episodes. Verdict at significance "
                  f"{ALPHA}: two-sided Mann-Whitney U (Welch's t beside it).", "",
                  f"| the paper's claim | here: late {unit}, mean (n) | difference | Mann-Whitney p | Welch p | "
                  "verdict |", "|---|---|---|---|---|---|"]
        for c in res["claims"]:
            (x, y), (nx, ny) = c["mean"], c["n"]
            lines.append(f"| {c['better']} > {c['worse']} | {scale * x:.2f} ({nx}) vs {scale * y:.2f} ({ny}) | "
                         f"{scale * c['difference']:+.2f} | {_p(c['mann_whitney_p'])} | {_p(c['welch_p'])} | "
                         f"{c['verdict']} |")
        for st in res["stalls"]:
            change = st.get("change")
            text = "n/a" if change is None else f"{scale * change['mean']:+.2f} [{scale * change['ci95'][0]:+.2f}, " \
                                                 f"{scale * change['ci95'][1]:+.2f}]"
            lines.append(f"| {st['algo']} stalls after {st['after']:,} episodes | change from episodes "
                         f"{st['after'] - 1000:,}-{st['after']:,} to the late window: {text} ({st['n']} runs) | | "
                         f"Wilcoxon (one-sided) p {_p(st['wilcoxon_p'])} | | {st['verdict']} |")
    spent = ", ".join(f"{algo} {hours:.2f}" for algo, hours in res["train_cpu_hours"].items())
    lines += ["", f"Training cost over the finished runs (their summary.json), CPU-hours: {spent}."]
    cost = res.get("cost")
    if cost:
        lines += ["", f"Cost of this invocation: {format_cost(cost)}."]
    lines += ["", f"Curves: curves.png (mean and 95 % band over runs, budget {res['budget']:g})."]
    return "\n".join(lines) + "\n"


def write_outputs(sweep: Sweep, cost: dict[str, Any] | None) -> dict[str, Any]:
    """results.json, results.md and curves.png in the sweep directory."""
    from tdec_policy.core.plotting import plot

    res = results(sweep, cost)
    write_json(sweep.out / "results.json", res)
    (sweep.out / "results.md").write_text(results_markdown(res))
    plot([sweep.run_dir(algo, run["seed"]) for algo, a in res["algorithms"].items() for run in a["runs"]],
         sweep.out / "curves.png",
         title=f"Simulation {sweep.sim} ({sweep.scenario}), budget {sweep.budget:g} ({sweep.episodes:,} episodes)")
    return res
