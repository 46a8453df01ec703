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

The package in stages, one module each (a module imports only those above it):

    paper       the paper's reference results (Table II, the claims of its text, the defaults)
    folder      what a sweep is, its folder, each run's state and summary, the journaled commit
    selection   each run's candidates, the pick of a run and of an algorithm, what is stale
    pools       the units of work (a slice, the scoring of models) and where they run: serial or Ray
    cost        calibration on this machine, the estimate, the cost line
    driver      run_sweep: feeds a pool, commits what comes back
    statistics  bootstrap intervals, late scores, the tests behind each verdict
    report      results.json, results.md, curves.png
    cli         ``tdec reproduce``'s parser and command
"""

from tdec_policy.core.reproduce.cli import add_parser, cmd_reproduce, sweep_from_args
from tdec_policy.core.reproduce.cost import (
    calibrate,
    calibration,
    estimate,
    format_cost,
    format_estimate,
    on_policy_cycle,
)
from tdec_policy.core.reproduce.driver import run_sweep
from tdec_policy.core.reproduce.folder import (
    INCOMING,
    SELECTION,
    SHIPPED,
    SLICES,
    SUMMARY,
    TEST_TRIALS_CSV,
    RunState,
    Sweep,
    check_identity,
    commit,
    eval_rows,
    finish_commit,
    read_files,
    read_json,
    read_trials,
    record_identity,
    run_states,
    run_summary,
    write_json,
    write_trials,
)
from tdec_policy.core.reproduce.paper import (
    PAPER_CLAIMS,
    PAPER_RANKING,
    PAPER_RUNS,
    PAPER_STALLS,
    PAPER_SUCCESS_A,
    SELECT_TRIALS,
    SIMS,
    TEST_TRIALS,
)
from tdec_policy.core.reproduce.pools import RayPool, SerialPool, run_slice, score_model, score_models
from tdec_policy.core.reproduce.report import results, results_markdown, write_outputs
from tdec_policy.core.reproduce.selection import (
    best_run,
    candidates,
    current_selection,
    selection_needed,
    selection_pick,
    selection_score,
    test_is_current,
    test_needed,
)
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
    window_mean,
)

__all__ = [
    "ALPHA", "INCOMING", "LATE_FRACTION", "PAPER_CLAIMS", "PAPER_RANKING", "PAPER_RUNS", "PAPER_STALLS",
    "PAPER_SUCCESS_A", "SELECTION", "SELECT_TRIALS", "SHIPPED", "SIMS", "SLICES", "SUMMARY", "TEST_TRIALS",
    "TEST_TRIALS_CSV", "RayPool", "RunState", "SerialPool", "Sweep", "add_parser", "best_run", "bootstrap_ci",
    "calibrate", "calibration", "candidates", "check_identity", "cmd_reproduce", "commit", "compare",
    "current_selection", "estimate", "eval_rows", "finish_commit", "finished_algorithms", "finished_runs",
    "format_cost", "format_estimate", "late_score", "on_policy_cycle", "read_files", "read_json", "read_trials",
    "record_identity", "results", "results_markdown", "run_slice", "run_states", "run_summary", "run_sweep",
    "score_key", "score_model", "score_models", "selection_needed", "selection_pick", "selection_score", "stall",
    "sweep_from_args", "test_is_current", "test_needed", "window_mean", "write_json", "write_outputs",
    "write_trials",
]
