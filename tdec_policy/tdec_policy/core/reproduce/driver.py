"""The driver: feeds a pool the sweep's slices, selections and tests, commits what comes back, and measures
the cost."""

from __future__ import annotations

import json
import time
from collections import deque
from typing import Any

from tdec_policy.core.config import to_dict
from tdec_policy.core.reproduce.folder import (
    SELECTION,
    SLICES,
    SUMMARY,
    TEST_TRIALS_CSV,
    Sweep,
    commit,
    read_files,
    run_states,
    run_summary,
    write_json,
    write_trials,
)
from tdec_policy.core.reproduce.pools import RayPool, SerialPool, run_slice, score_model, score_models
from tdec_policy.core.reproduce.selection import best_run, candidates, selection_needed, test_needed


def run_sweep(sweep: Sweep, pool: SerialPool | RayPool, estimated_cpu_hours: float,
              start: float | None = None) -> dict[str, Any]:
    """Train every unfinished run slice by slice, test each algorithm's best model; return the cost.

    ``start`` (a ``time.perf_counter()``) is when the sweep began, Ray's start-up included.
    """
    from tdec_policy.core.seeds import SELECT_SEED_BASE, TEST_SEED_BASE

    start = time.perf_counter() if start is None else start
    states = {(s.algo, s.seed): s for s in run_states(sweep)}
    for state in states.values():  # trained to the end, but the driver stopped before writing the summary
        if not state.finished and state.episode >= sweep.episodes:
            write_json(sweep.run_dir(state.algo, state.seed) / SUMMARY, run_summary(sweep, state))
            state.finished = True
    ready: deque[tuple[str, Any]] = deque(("select", key) for key, s in states.items() if selection_needed(sweep, s))
    ready.extend(("test", algo) for algo in sweep.algos if test_needed(sweep, algo, states))
    ready.extend(("run", key) for key, s in states.items() if not s.finished)
    cpu_seconds = wall_seconds = 0.0
    tasks, failures = 0, []
    while ready or pool.in_flight():
        while ready and pool.in_flight() < pool.workers:
            kind, key = ready.popleft()
            if kind == "run":
                train_cfg, algo_cfg = sweep.configs(*key)
                files = read_files(sweep.run_dir(*key))
                pool.submit((kind, key), run_slice, to_dict(train_cfg), to_dict(algo_cfg), files,
                            sweep.slice_episodes())
            elif kind == "select":
                data = [(sweep.run_dir(*key) / f).read_bytes() for f, _ in candidates(sweep, *key)]
                pool.submit((kind, key), score_models, data, sweep.select_trials, SELECT_SEED_BASE)
            else:
                seed, _, file = best_run(sweep, key)
                data = (sweep.run_dir(key, seed) / file).read_bytes()
                pool.submit((kind, key), score_model, data, sweep.test_trials, TEST_SEED_BASE, True)
        try:
            (kind, key), out = pool.next_done()
        except Exception as exc:  # a task that raised, or whose retries ran out: the sweep goes on without it
            failures.append(repr(exc))
            continue
        tasks += 1
        cpu_seconds += out["cpu_seconds"]
        wall_seconds += out["wall_seconds"]
        if kind == "run":
            state = states[key]
            record = {k: v for k, v in out.items() if k != "files"}
            state.slices.append(record)
            run_dir = sweep.run_dir(*key)
            commit(run_dir, {**out["files"], SLICES: json.dumps(state.slices, indent=1).encode()})
            if state.episode < sweep.episodes:  # next in line: runs finish one after another, not all at the end
                ready.appendleft((kind, key))
                continue
            write_json(run_dir / SUMMARY, run_summary(sweep, state))
            state.finished = True
            (run_dir / "replay.pt").unlink(missing_ok=True)  # the last slice published the run: no resume
            if selection_needed(sweep, state):  # short tasks first: their results arrive as runs finish
                ready.appendleft(("select", key))
            elif test_needed(sweep, key[0], states):
                ready.appendleft(("test", key[0]))
        elif kind == "select":
            scored = [{"file": f, "record": r, "result": res}
                      for (f, r), res in zip(candidates(sweep, *key), out.pop("results"), strict=True)]
            write_json(sweep.run_dir(*key) / SELECTION,
                       {"algo": key[0], "seed": key[1], "trials": sweep.select_trials, "seed_base": SELECT_SEED_BASE,
                        "candidates": scored, **out})
            if test_needed(sweep, key[0], states):
                ready.appendleft(("test", key[0]))
        else:
            seed, best, file = best_run(sweep, key)
            write_trials(sweep.out / key / TEST_TRIALS_CSV, out.pop("trials"))
            write_json(sweep.out / key / "test.json", {"algo": key, "seed": seed, "best": best, "file": file,
                                                       "trials": sweep.test_trials,
                                                       "select_trials": sweep.select_trials,
                                                       "select_final": sweep.select_final, "budget": sweep.budget,
                                                       "episodes": sweep.episodes, **out})
    wall = time.perf_counter() - start
    if failures:
        raise SystemExit("tdec reproduce: tasks failed (finished runs are kept; run the same command again to "
                         "continue):\n" + "\n".join(failures))
    return {"estimated_cpu_hours": estimated_cpu_hours, "cpu_hours": cpu_seconds / 3600, "wall_hours": wall / 3600,
            "tasks": tasks, "workers": pool.workers, "speedup": cpu_seconds / wall if wall > 0 else 0.0,
            "speedup_wall": wall_seconds / wall if wall > 0 else 0.0}
