"""Which model is tested: each finished run's candidates scored on the selection seeds, the pick of a run
and of an algorithm, and whether a selection or a test is missing or stale."""

from __future__ import annotations

from typing import Any

from tdec_policy.core.reproduce.folder import SELECTION, SUMMARY, RunState, Sweep, read_json


def candidates(sweep: Sweep, algo: str, seed: int) -> list[tuple[str, dict[str, Any]]]:
    """A finished run's best models as (file, evaluation): best.pt, and checkpoint.pt (the final model)
    when its evaluation ties the best one, which best.pt, the earliest of the ties, is not; with
    ``select_final``, checkpoint.pt whenever it is another model than best.pt. A 10-trial evaluation
    that scores 10/10 early keeps a later, better model out of the selection (issue 23: B's final
    models beat their best.pt in 4 of 5 runs over 1,000 test trials)."""
    from tdec_policy.core.checkpoint import is_better

    summary = read_json(sweep.run_dir(algo, seed) / SUMMARY)
    best = summary["best"]
    final = {k: summary["final"][k] for k in ("episode", "success_rate", "mean_return")}
    other = final["episode"] != best["episode"]
    scored = other and (sweep.select_final or not is_better(best, final))
    return [("best.pt", best)] + ([("checkpoint.pt", final)] if scored else [])


def current_selection(sweep: Sweep, algo: str, seed: int) -> dict[str, Any] | None:
    """The run's selection.json if it scores the run's present candidates over ``select_trials`` on the
    selection seeds."""
    from tdec_policy.core.seeds import SELECT_SEED_BASE

    run_dir = sweep.run_dir(algo, seed)
    selection = read_json(run_dir / SELECTION)
    if selection is None or not (run_dir / SUMMARY).is_file():
        return None
    current = ([{"file": f, "record": r} for f, r in candidates(sweep, algo, seed)], sweep.select_trials,
               SELECT_SEED_BASE)
    scored = [{"file": c["file"], "record": c["record"]} for c in selection.get("candidates", [])]
    return selection if (scored, selection["trials"], selection.get("seed_base")) == current else None


def selection_pick(scored: list[dict[str, Any]], trials: int) -> dict[str, Any]:
    """The pick among candidates scored over the same ``trials`` selection trials (``c["result"]``).

    Success decides only where it is told apart: of the candidates whose success rate is not
    significantly below the highest one (two-sided Fisher's exact test at ALPHA over ``trials``), the
    best mean return; the earliest on ties. Success first outright let 1 success in 1,000 trials pick
    the model with the worst return of ten (C, issue 26). Without a success rate, the best mean return.
    """
    rates = [c["result"]["success_rate"] for c in scored]
    eligible = list(range(len(scored)))
    if None not in rates:
        from scipy.stats import fisher_exact

        from tdec_policy.core.reproduce.statistics import ALPHA

        wins = [round(r * trials) for r in rates]
        top = max(eligible, key=lambda i: (wins[i], scored[i]["result"]["mean_return"], -i))
        eligible = [i for i in eligible if i == top or fisher_exact(
            [[wins[top], trials - wins[top]], [wins[i], trials - wins[i]]]).pvalue >= ALPHA]
    return scored[max(eligible, key=lambda i: (scored[i]["result"]["mean_return"], -i))]


def selection_needed(sweep: Sweep, state: RunState) -> bool:
    return sweep.select_trials > 0 and state.finished and current_selection(sweep, state.algo, state.seed) is None


def best_run(sweep: Sweep, algo: str) -> tuple[int, dict[str, Any], str]:
    """(seed, its evaluation, file) of the picked model: by :func:`selection_pick` over every run's pick
    (or, with ``select_trials`` 0, best.pt of the best 10-trial evaluation, success first); the lowest
    seed on ties. Every run is finished and, with selection, scored."""
    from tdec_policy.core.checkpoint import is_better

    seeds = range(1, sweep.runs + 1)
    if sweep.select_trials > 0:
        picks = []
        for seed in seeds:
            selection = current_selection(sweep, algo, seed)
            assert selection is not None, f"{algo} seed {seed} has no selection score"
            picks.append({"seed": seed, **selection_pick(selection["candidates"], selection["trials"])})
        pick = selection_pick(picks, sweep.select_trials)
        return pick["seed"], pick["record"], pick["file"]
    best_seed, best = 0, None
    for seed in seeds:
        record = read_json(sweep.run_dir(algo, seed) / SUMMARY)["best"]
        if is_better(record, best):
            best_seed, best = seed, record
    assert best is not None
    return best_seed, best, "best.pt"


def test_needed(sweep: Sweep, algo: str, states: dict[tuple[str, int], RunState]) -> bool:
    """All the algorithm's runs are finished and scored, and its picked model's test is missing or stale."""
    runs = [states[(algo, seed)] for seed in range(1, sweep.runs + 1)]
    if not all(s.finished for s in runs) or any(selection_needed(sweep, s) for s in runs):
        return False
    done = read_json(sweep.out / algo / "test.json")
    seed, best, file = best_run(sweep, algo)
    if done is None:
        return True
    tested = (done["seed"], done["best"], done.get("file", "best.pt"), done["trials"], done.get("select_trials", 0),
              done.get("select_final", False))
    return tested != (seed, best, file, sweep.test_trials, sweep.select_trials, sweep.select_final)


def selection_score(sweep: Sweep, algo: str, seed: int) -> dict[str, Any] | None:
    """The run's best candidate over the selection trials (file, episode, success rate, mean return)."""
    selection = current_selection(sweep, algo, seed)
    if selection is None:
        return None
    pick = selection_pick(selection["candidates"], selection["trials"])
    return {"trials": selection["trials"], "file": pick["file"], "episode": pick["record"]["episode"],
            **{k: pick["result"][k] for k in ("success_rate", "mean_return")}}


def test_is_current(sweep: Sweep, algo: str, seeds: list[int], test: dict[str, Any]) -> bool:
    """Whether test.json tests the model that the folder's finished runs pick now, by the test's rule."""
    trials = test.get("select_trials", 0)
    probe = Sweep(sweep.sim, [algo], len(seeds), sweep.budget, sweep.out, select_trials=trials,
                  select_final=test.get("select_final", False))
    if seeds != list(range(1, len(seeds) + 1)):  # a gap in the seeds: the pick was not over these runs
        return False
    if trials > 0 and any(current_selection(probe, algo, seed) is None for seed in seeds):
        return False
    seed, _, file = best_run(probe, algo)
    return (seed, file) == (test["seed"], test.get("file", "best.pt"))
