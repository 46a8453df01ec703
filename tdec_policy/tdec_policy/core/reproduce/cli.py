"""``tdec reproduce``'s command line: the parser, the sweep it describes, and the command."""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import fields
from pathlib import Path

from tdec_policy.core.config import AlgoConfig, parse_assignments
from tdec_policy.core.errors import UserError
from tdec_policy.core.reproduce.cost import estimate, format_cost, format_estimate
from tdec_policy.core.reproduce.driver import run_sweep
from tdec_policy.core.reproduce.folder import Sweep, check_identity, record_identity, run_states
from tdec_policy.core.reproduce.paper import PAPER_RUNS, SELECT_TRIALS, SIMS, TEST_TRIALS
from tdec_policy.core.reproduce.pools import RayPool, SerialPool
from tdec_policy.core.reproduce.report import write_outputs


def add_parser(sub: argparse._SubParsersAction) -> None:
    from tdec_policy.core import reproduce  # the package's docstring describes the command

    p = sub.add_parser("reproduce", help="the paper's protocol: E runs per algorithm, best models, 1,000-trial tests",
                       description=reproduce.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", required=True, choices=sorted(SIMS), help="A (treasure_hunt), B (navigation), "
                   "C (dynamic_targets)")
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
    p.add_argument("--workers", type=int, default=None,
                   help="concurrent tasks (default: this machine's cores, or the cluster's CPUs); 0: no Ray, "
                        "everything in this process")
    p.add_argument("--address", default=None, help="join this Ray cluster (host:port of `ray start --head`)")
    p.add_argument("--slices", type=int, default=10, help="a run is trained in about this many tasks (default 10)")
    p.add_argument("--max-retries", type=int, default=3, help="Ray retries of a task whose worker dies")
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
