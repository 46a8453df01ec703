"""Which model is tested: each finished run's candidates scored on the selection seeds, the pick of a run
and of an algorithm, and whether a selection or a test is missing or stale."""

from __future__ import annotations

from typing import Any

from tdec_policy.core.reproduce.folder import SELECTION, SUMMARY, RunState, Sweep, read_json


def candidates(sweep: Sweep, algo: str, seed: int) -> list[tuple[str, dict[str, Any]]]:
    """A finished run's best models as (file, evaluation): best.pt, and checkpoint.pt when the final
    evaluation (of the final model) ties the best one, which best.pt, the earliest of the ties, is not."""
    from tdec_policy.core.checkpoint import is_better

    summary = read_json(sweep.run_dir(algo, seed) / SUMMARY)
    best = summary["best"]
    final = {k: summary["final"][k] for k in ("episode", "success_rate", "mean_return")}
    tied = final["episode"] != best["episode"] and not is_better(best, final)
    return [("best.pt", best)] + ([("checkpoint.pt", final)] if tied else [])


def current_selection(sweep: Sweep, algo: str, seed: int) -> dict[str, Any] | None:
    """The run's selection.json if it scores the run's present candidates over ``select_trials`` on the
    selection seeds."""
    from tdec_policy.core.evaluate import SELECT_SEED_BASE

    run_dir = sweep.run_dir(algo, seed)
    selection = read_json(run_dir / SELECTION)
    if selection is None or not (run_dir / SUMMARY).is_file():
        return None
    current = ([{"file": f, "record": r} for f, r in candidates(sweep, algo, seed)], sweep.select_trials,
               SELECT_SEED_BASE)
    scored = [{"file": c["file"], "record": c["record"]} for c in selection.get("candidates", [])]
    return selection if (scored, selection["trials"], selection.get("seed_base")) == current else None


def pick_of_run(candidates_scored: list[dict[str, Any]]) -> dict[str, Any]:
    """The best of a run's scored candidates (best.pt first on ties)."""
    from tdec_policy.core.checkpoint import is_better

    pick = candidates_scored[0]
    for c in candidates_scored[1:]:
        if is_better(c["result"], pick["result"]):
            pick = c
    return pick


def selection_needed(sweep: Sweep, state: RunState) -> bool:
    return sweep.select_trials > 0 and state.finished and current_selection(sweep, state.algo, state.seed) is None


def best_run(sweep: Sweep, algo: str) -> tuple[int, dict[str, Any], str]:
    """(seed, its evaluation, file) of the picked model: the best selection score over every run's
    candidates (or, with ``select_trials`` 0, best.pt of the best 10-trial evaluation); the lowest seed
    on ties. Every run is finished and, with selection, scored."""
    from tdec_policy.core.checkpoint import is_better

    best_seed, best, best_file, best_score = 0, None, "best.pt", None
    for seed in range(1, sweep.runs + 1):
        if sweep.select_trials > 0:
            selection = current_selection(sweep, algo, seed)
            assert selection is not None, f"{algo} seed {seed} has no selection score"
            pick = pick_of_run(selection["candidates"])
            record, file, score = pick["record"], pick["file"], pick["result"]
        else:
            record, file = read_json(sweep.run_dir(algo, seed) / SUMMARY)["best"], "best.pt"
            score = record
        if is_better(score, best_score):
            best_seed, best, best_file, best_score = seed, record, file, score
    assert best is not None
    return best_seed, best, best_file


def test_needed(sweep: Sweep, algo: str, states: dict[tuple[str, int], RunState]) -> bool:
    """All the algorithm's runs are finished and scored, and its picked model's test is missing or stale."""
    runs = [states[(algo, seed)] for seed in range(1, sweep.runs + 1)]
    if not all(s.finished for s in runs) or any(selection_needed(sweep, s) for s in runs):
        return False
    done = read_json(sweep.out / algo / "test.json")
    seed, best, file = best_run(sweep, algo)
    if done is None:
        return True
    tested = (done["seed"], done["best"], done.get("file", "best.pt"), done["trials"], done.get("select_trials", 0))
    return tested != (seed, best, file, sweep.test_trials, sweep.select_trials)


def selection_score(sweep: Sweep, algo: str, seed: int) -> dict[str, Any] | None:
    """The run's best candidate over the selection trials (file, episode, success rate, mean return)."""
    selection = current_selection(sweep, algo, seed)
    if selection is None:
        return None
    pick = pick_of_run(selection["candidates"])
    return {"trials": selection["trials"], "file": pick["file"], "episode": pick["record"]["episode"],
            **{k: pick["result"][k] for k in ("success_rate", "mean_return")}}


def test_is_current(sweep: Sweep, algo: str, seeds: list[int], test: dict[str, Any]) -> bool:
    """Whether test.json tests the model that the folder's finished runs pick now, by the test's rule."""
    trials = test.get("select_trials", 0)
    probe = Sweep(sweep.sim, [algo], len(seeds), sweep.budget, sweep.out, select_trials=trials)
    if seeds != list(range(1, len(seeds) + 1)):  # a gap in the seeds: the pick was not over these runs
        return False
    if trials > 0 and any(current_selection(probe, algo, seed) is None for seed in seeds):
        return False
    seed, _, file = best_run(probe, algo)
    return (seed, file) == (test["seed"], test.get("file", "best.pt"))
