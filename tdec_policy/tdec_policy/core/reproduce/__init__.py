"""``tdec reproduce``: the paper's experimental protocol as one command, run serially or on Ray.

The protocol, its outputs and how it runs are the command's description, in ``cli``'s docstring
(``tdec reproduce --help``). Every public name stays importable from this package.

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
