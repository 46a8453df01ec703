"""``tdec reproduce``: the paper's experimental protocol as one command, run serially or on Ray.

The protocol (Sec. VI of the paper): for each algorithm, E independent runs (seeds 1..E) of a fraction
F of the paper's episodes (Tables I, III, IV); every run evaluated on the paper's schedule (every 50
episodes on A, 100 on B and C, 10 deterministic trials on fixed seeds: what :func:`train` does with
the paper's defaults); each run keeps its best checkpoint beside its last; the best of these best
models is tested over 1,000 trials (Table II, Figs. 5, 8, 11).

Which best model is "the best of the 15" the paper leaves to its 10-trial evaluations, and on A those
tie: several runs score 10/10, and 10 trials cannot tell a 95 % model from a 99 % one (a 94.7 %
model passes 10/10 with probability 0.58), and best.pt keeps the earliest of a run's tied evaluations.
So each finished run's candidates, its best model and (when its last evaluation ties the best one)
its final model, are scored again over ``--select-trials`` episodes on seeds of their own
(``SELECT_SEED_BASE``, disjoint from the training evaluations and from the test); the best of those
scores picks the model, and the test then runs on the test seeds, so it stays an unbiased estimate
of the picked model. ``--select-trials 0`` is the literal rule: best.pt of the best 10-trial
evaluation, the lowest seed on ties. ``--select-final`` scores every run's final model as well, not
only on a tie: a 10/10 evaluation early in a run otherwise keeps a later, better model out (issue 23);
each test.json records the rule that picked it, and the paper's sweeps keep the default.

Output directory (every file names the budget fraction)::

    sweep.json                 what the sweep is (simulation, budget, overrides); checked on resume
    <algo>/seed_<k>/           one run: train.csv, eval.csv, checkpoint.pt, best.pt, best.json,
                               replay.pt (uncommitted), slices.json (each slice's cost and result),
                               summary.json (written last: the run is finished),
                               selection.json (its candidates over --select-trials episodes)
    <algo>/test.json           the picked best model over --test-trials episodes
    <algo>/test_trials.csv     that test's record: each trial's seed, holistic return and success
    results.json               every number, per algorithm and run, and the cost
    results.md                 the table beside the paper's (Table II on A, the rankings on B and C)
    curves.png                 learning curves, mean and 95 % band over runs, holistic and per task

How it runs: a run is trained in slices of about 1/``slices`` of its episodes (a multiple of the
evaluation interval, so slicing adds no evaluation), each one call of :func:`run_slice`. That call
receives the run's files as bytes, continues the run exactly (``train(..., resume=True,
stop_after=K)``) in a scratch directory and returns the new files; the driver commits them into the
run directory (:func:`commit`, journaled). Nothing stays on a worker's disk and a worker that dies
costs one slice. With Ray each call is a task of 1 CPU (torch at 1 thread) that Ray retries when
its worker dies; with ``--workers 0`` the same calls run one after another in this process, with
the same results. An interrupted sweep started again keeps its finished runs (summary.json) and
continues the others from their last committed slice. A run's next slice goes to the front of the
queue, so W workers train W runs to the end before starting others: finished runs (and their files
to commit) arrive all along a long sweep, not all at its end.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import fields
from pathlib import Path

from tdec_policy.core.arguments import count
from tdec_policy.core.config import AlgoConfig, parse_assignments
from tdec_policy.core.errors import UserError
from tdec_policy.core.reproduce.cost import estimate, format_cost, format_estimate
from tdec_policy.core.reproduce.driver import run_sweep
from tdec_policy.core.reproduce.folder import Sweep, check_identity, record_identity, run_states
from tdec_policy.core.reproduce.paper import PAPER_RUNS, SELECT_TRIALS, SIMS, TEST_TRIALS
from tdec_policy.core.reproduce.pools import RayPool, SerialPool
from tdec_policy.core.reproduce.report import write_outputs


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the paper's protocol: E runs per algorithm, best models, 1,000-trial tests",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", required=True, choices=sorted(SIMS), help="A (treasure_hunt), B (navigation), "
                   "C (dynamic_targets), O (obstacles: not the paper's; budget 1 = 5,000 episodes of 200 steps)")
    p.add_argument("--algos", required=True, help="comma-separated algorithms, e.g. maq_tdec,maq")
    p.add_argument("--runs", type=int, default=PAPER_RUNS, help=f"runs per algorithm, seeds 1..E (paper: {PAPER_RUNS})")
    p.add_argument("--budget", type=float, default=1.0, help="fraction of the paper's episodes (default 1)")
    p.add_argument("--out", type=Path, required=True, help="sweep directory (continued if it exists)")
    p.add_argument("--test-trials", type=int, default=TEST_TRIALS, help="test episodes of the best model")
    p.add_argument("--select-trials", type=int, default=SELECT_TRIALS,
                   help=f"episodes scoring each run's best model to pick the one tested (default {SELECT_TRIALS}; "
                        "0: the best 10-trial evaluation picks)")
    p.add_argument("--select-final", action="store_true",
                   help="score every run's final model beside its best model (default: only where their "
                        "10-trial evaluations tie); recorded in each test.json")
    p.add_argument("--workers", type=count(0), default=None,
                   help="concurrent tasks (default: this machine's cores, or the cluster's CPUs); 0: no Ray, "
                        "everything in this process")
    p.add_argument("--address", default=None, help="join this Ray cluster (host:port of `ray start --head`)")
    p.add_argument("--slices", type=count(1), default=10, help="a run is trained in about this many tasks (default 10)")
    p.add_argument("--max-retries", type=count(0), default=3, help="Ray retries of a task whose worker dies")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="hyper-parameter override for every run (repeatable)")
    p.add_argument("--dry-run", action="store_true", help="print the runs, environment steps and estimated CPU-hours")
    p.add_argument("--recalibrate", action="store_true", help="measure the per-step cost again (not the cache)")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: write results.json, results.md and curves.png from the folder's finished runs")
    p.set_defaults(func=cmd_reproduce)


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    """The sweep the arguments describe; a bad one is a UserError (one line, exit 2), before anything runs."""
    from tdec_policy.core.algos import ALGORITHMS, check_config

    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    unknown = [a for a in algos if a not in ALGORITHMS]
    if not algos or unknown:
        raise UserError(f"unknown algorithm(s) {unknown}; choose from {', '.join(ALGORITHMS)}")
    try:
        overrides = parse_assignments(args.overrides)
    except ValueError as exc:
        raise UserError(f"--set {exc}") from None
    unread = sorted(k for k in overrides if k in {f.name for f in fields(AlgoConfig)}
                    and not any(k in ALGORITHMS[a].reads for a in algos))
    if unread:
        raise UserError(f"none of {', '.join(algos)} reads {', '.join(unread)}")
    banned = {"episodes", "seed", "algo", "scenario"} & set(overrides)
    if banned:
        raise UserError(f"{sorted(banned)} are the sweep's own (--budget, --runs, --algos, --sim)")
    if args.runs < 1 or args.budget <= 0 or args.test_trials < 1 or args.select_trials < 0:
        raise UserError("--runs, --budget and --test-trials must be positive, --select-trials "
                         "at least 0")
    if args.select_final and args.select_trials == 0:
        raise UserError("--select-final scores final models over the selection trials; --select-trials is 0")
    sweep = Sweep(args.sim, algos, args.runs, args.budget, args.out, overrides, args.test_trials, args.slices,
                  args.select_trials, args.select_final)
    try:
        for algo in algos:  # a setting an algorithm cannot run with is refused before anything runs
            check_config(algo, sweep.configs(algo, 1)[1])
    except (KeyError, ValueError) as exc:
        raise UserError(f"{exc}") from None
    return sweep


def cmd_reproduce(args: argparse.Namespace) -> int:
    sweep = sweep_from_args(args)
    check_identity(sweep)  # before anything is calibrated, estimated or written
    states = run_states(sweep)
    est = estimate(sweep, states, refresh=args.recalibrate)
    serial = args.workers == 0
    planned_workers = 1 if serial else (args.workers or (os.cpu_count() or 1))
    print(format_estimate(sweep, states, est, planned_workers), flush=True)
    if args.dry_run:
        return 0
    record_identity(sweep)
    if args.report_only:
        write_outputs(sweep, None)
        print((sweep.out / "results.md").read_text())
        return 0
    start = time.perf_counter()
    pool: SerialPool | RayPool = SerialPool() if serial else RayPool(args.address, args.workers, args.max_retries)
    try:
        cost = run_sweep(sweep, pool, est["cpu_hours"], start)
    finally:
        pool.close()
    res = write_outputs(sweep, cost)
    print((sweep.out / "results.md").read_text())
    print(f"cost: {format_cost(cost)}")
    # Every algorithm in the folder, null where no pick is tested yet (runs another invocation has not picked)
    print(json.dumps({"results": str(sweep.out / "results.json"), "budget": res["budget"],
                      **{a: r["best_model"] and r["best_model"]["success_rate"]
                         for a, r in res["algorithms"].items()}}))
    return 0
