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
evaluation, the lowest seed on ties.

Output directory (every file names the budget fraction)::

    sweep.json                 what the sweep is (simulation, budget, overrides); checked on resume
    <algo>/seed_<k>/           one run: train.csv, eval.csv, checkpoint.pt, best.pt, best.json,
                               replay.pt (uncommitted), slices.json (each slice's cost and result),
                               summary.json (written last: the run is finished),
                               selection.json (its candidates over --select-trials episodes)
    <algo>/test.json           the picked best model over --test-trials episodes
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
import csv
import hashlib
import io
import json
import logging
import math
import os
import shutil
import socket
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from tdec_policy.core.config import (
    AlgoConfig,
    TrainConfig,
    apply_overrides,
    from_dict,
    paper_defaults,
    parse_assignments,
    to_dict,
)

# --------------------------------------------------------------------------------------------------
# The paper's reference results
# --------------------------------------------------------------------------------------------------

SIMS = {"A": "treasure_hunt", "B": "navigation", "C": "dynamic_targets"}

# Table II of the paper ("Success rate for simulation A with the best performance"): success rate
# in % over 1,000 trials of the best model of 15 runs per algorithm.
PAPER_SUCCESS_A = {
    "maq_tdec": 98.4, "maq": 96.4, "vdn_tdec": 99.4, "vdn": 99.2, "qmix_tdec": 99.9, "qmix": 99.0,
    "distillation": 90.1,
}
# The paper gives no numbers for B and C (Figs. 7-8 and 10-11 are plots); its text orders the
# algorithms. Each claim (better, worse) is about the best models' average return over 1,000 trials.
PAPER_CLAIMS = {
    # Sec. VI-B, text after Fig. 8: "the proposed MADPG-TDec algorithm outperforms the MADPG, VDN, and
    # QMIX ... both of VDN-TDec and QMIX-TDec achieve significant improvement of the performance and even
    # outperform MADPG-TDec" (Distillation is not shown on B and C).
    "B": [("madpg_tdec", "madpg"), ("madpg_tdec", "vdn"), ("madpg_tdec", "qmix"), ("vdn_tdec", "madpg_tdec"),
          ("qmix_tdec", "madpg_tdec"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix")],
    # Sec. VI-C, text after Fig. 10: "the MADPG-TDec algorithm gets the best performance compared with
    # others, and all the task decomposition-based approaches get a significant improvement of the
    # performance compared with the corresponding baselines".
    "C": [("madpg_tdec", "madpg"), ("madpg_tdec", "vdn_tdec"), ("madpg_tdec", "vdn"), ("madpg_tdec", "qmix_tdec"),
          ("madpg_tdec", "qmix"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix")],
}
# Table II: every TDec variant above its baseline, and MAQ-TDec above Distillation (98.4 vs 90.1).
PAPER_CLAIMS["A"] = [("maq_tdec", "maq"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix"), ("maq_tdec", "distillation")]
# Sec. VI-C, text after Fig. 10: MADPG "stops learning after 2,000 episodes" while MADPG-TDec goes on.
PAPER_STALLS = {"C": [("madpg", 2000)]}
PAPER_RANKING = {  # the same, as tiers (best first) for the table
    "B": [["vdn_tdec", "qmix_tdec"], ["madpg_tdec"], ["madpg", "vdn", "qmix"]],
    "C": [["madpg_tdec"], ["vdn_tdec", "qmix_tdec", "madpg", "vdn", "qmix"]],
}
PAPER_RUNS = 15
TEST_TRIALS = 1000
SELECT_TRIALS = 1000  # 1,000 trials tell 97 % from 99 % (standard error about 0.5 points); 4-20 s a model here

# --------------------------------------------------------------------------------------------------
# What a sweep is
# --------------------------------------------------------------------------------------------------


@dataclass
class Sweep:
    """A sweep's definition: simulation, algorithms, runs per algorithm, budget fraction, overrides."""

    sim: str
    algos: list[str]
    runs: int
    budget: float
    out: Path
    overrides: dict[str, str] = field(default_factory=dict)
    test_trials: int = TEST_TRIALS
    slices: int = 10
    select_trials: int = SELECT_TRIALS

    @property
    def scenario(self) -> str:
        return SIMS[self.sim]

    @property
    def paper_episodes(self) -> int:
        return paper_defaults(self.scenario)[0].episodes

    @property
    def episodes(self) -> int:
        return max(1, round(self.budget * self.paper_episodes))

    def budget_text(self) -> str:
        return (f"budget {self.budget:g} of the paper's {self.paper_episodes:,} episodes = {self.episodes:,} "
                f"episodes per run")

    def configs(self, algo: str, seed: int) -> tuple[TrainConfig, AlgoConfig]:
        """The paper's defaults for the simulation, then ``overrides``; the episodes are the budget's."""
        train_cfg, algo_cfg = apply_overrides(*paper_defaults(self.scenario), self.overrides)
        train_cfg.algo, train_cfg.seed, train_cfg.episodes = algo, seed, self.episodes
        train_cfg.progress = train_cfg.tensorboard = False
        return train_cfg, algo_cfg

    def slice_episodes(self) -> int:
        """Episodes per slice: about 1/slices of a run, a multiple of the evaluation interval."""
        interval = max(self.configs(self.algos[0], 1)[0].eval_interval, 1)
        return interval * max(1, math.ceil(self.episodes / max(self.slices, 1) / interval))

    def run_dir(self, algo: str, seed: int) -> Path:
        return self.out / algo / f"seed_{seed}"

    def identity(self) -> dict[str, Any]:
        return {"sim": self.sim, "scenario": self.scenario, "budget": self.budget, "episodes": self.episodes,
                "overrides": self.overrides}


# --------------------------------------------------------------------------------------------------
# A run's files on the driver: read for shipping, committed back atomically
# --------------------------------------------------------------------------------------------------

SHIPPED = ("checkpoint.pt", "replay.pt", "best.pt", "best.json", "train.csv", "eval.csv")  # to and from a slice
SLICES, SUMMARY, SELECTION, INCOMING = "slices.json", "summary.json", "selection.json", ".incoming"


def read_files(run_dir: Path) -> dict[str, bytes]:
    """The files a slice continues from."""
    return {name: (run_dir / name).read_bytes() for name in SHIPPED if (run_dir / name).is_file()}


def commit(run_dir: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` into ``run_dir`` all or nothing: staged in .incoming/, marked complete, then moved."""
    incoming = run_dir / INCOMING
    shutil.rmtree(incoming, ignore_errors=True)
    incoming.mkdir(parents=True)
    for name, data in files.items():
        (incoming / name).write_bytes(data)
    (incoming / "COMPLETE").touch()
    finish_commit(run_dir)


def finish_commit(run_dir: Path) -> None:
    """Complete a commit that was marked complete (after a crash too); discard one that was not."""
    incoming = run_dir / INCOMING
    if not (incoming / "COMPLETE").is_file():
        shutil.rmtree(incoming, ignore_errors=True)
        return
    for path in incoming.iterdir():
        if path.name != "COMPLETE":
            os.replace(path, run_dir / path.name)
    (incoming / "COMPLETE").unlink()
    incoming.rmdir()


def write_json(path: Path, data: Any) -> None:
    """Atomic write; the temporary is named after this process because serial drivers of distinct
    algorithms share an output folder (and its ``sweep.json``)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def read_json(path: Path, default: Any = None) -> Any:
    return json.loads(path.read_text()) if path.is_file() else default


# --------------------------------------------------------------------------------------------------
# The units of work: pure functions of bytes, run on a Ray worker or in this process
# --------------------------------------------------------------------------------------------------


def _where() -> dict[str, Any]:
    """Host, process and (inside a Ray task) Ray node of the caller."""
    where: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid(), "node": None}
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        where["node"] = ray.get_runtime_context().get_node_id()
    return where


def run_slice(train_cfg: dict, algo_cfg: dict, files: dict[str, bytes], stop_after: int) -> dict[str, Any]:
    """Continue a run from ``files`` for ``stop_after`` episodes; return its new files, result and cost."""
    cpu, wall = time.process_time(), time.perf_counter()
    import torch

    from tdec_policy.core.train import train

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="tdec-slice-") as tmp:
        work = Path(tmp)
        for name, data in files.items():
            (work / name).write_bytes(data)
        result = train(from_dict(TrainConfig, train_cfg), from_dict(AlgoConfig, algo_cfg), work, resume=True,
                       stop_after=stop_after)
        out = {name: (work / name).read_bytes() for name in SHIPPED if (work / name).is_file()}
    return {"files": out, "result": result, "cpu_seconds": time.process_time() - cpu,
            "wall_seconds": time.perf_counter() - wall, **_where()}


def score_models(checkpoints: list[bytes], trials: int, seed_base: int) -> dict[str, Any]:
    """:func:`score_model` of each checkpoint: one task scores all of a run's candidates."""
    cpu, wall = time.process_time(), time.perf_counter()
    results = [score_model(c, trials, seed_base)["result"] for c in checkpoints]
    return {"results": results, "cpu_seconds": time.process_time() - cpu, "wall_seconds": time.perf_counter() - wall,
            **_where()}


def score_model(checkpoint: bytes, trials: int, seed_base: int) -> dict[str, Any]:
    """Deterministic evaluation of a checkpoint over ``trials`` episodes on seeds ``seed_base + j``
    (the test: ``tdec eval``'s seeds; the selection: ``SELECT_SEED_BASE``)."""
    cpu, wall = time.process_time(), time.perf_counter()
    import torch

    from tdec_policy.core.evaluate import evaluate_checkpoint

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="tdec-test-") as tmp:
        path = Path(tmp) / "best.pt"
        path.write_bytes(checkpoint)
        result = evaluate_checkpoint(path, trials, seed_base)
    result = {k: v for k, v in result.items() if k != "runs"}
    return {"result": result, "cpu_seconds": time.process_time() - cpu, "wall_seconds": time.perf_counter() - wall,
            **_where()}


# --------------------------------------------------------------------------------------------------
# Where the work runs: in this process, or as Ray tasks
# --------------------------------------------------------------------------------------------------


class SerialPool:
    """Runs each submitted call in this process, in order, when its result is asked for."""

    workers = 1

    def __init__(self) -> None:
        self.queue: deque[tuple[Any, Callable[..., Any], tuple]] = deque()

    def submit(self, token: Any, fn: Callable[..., Any], *args: Any) -> None:
        self.queue.append((token, fn, args))

    def in_flight(self) -> int:
        return len(self.queue)

    def next_done(self) -> tuple[Any, Any]:
        token, fn, args = self.queue.popleft()
        return token, fn(*args)

    def close(self) -> None:
        pass


class RayPool:
    """Each call is a Ray task of 1 CPU, retried ``max_retries`` times if its worker or node dies.

    Without ``address`` a local Ray is started with ``workers`` CPUs (default: this machine's cores),
    on the loopback interface, without dashboard, metrics or usage statistics; with ``address`` the
    driver joins that cluster (``ray start --head`` / ``ray start --address=...``) and ``workers``
    defaults to its CPUs.
    """

    def __init__(self, address: str | None, workers: int | None, max_retries: int) -> None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports home
        if not address:
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local only: bind to the loopback
        import ray

        self.ray = ray
        if address:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, logging_level=logging.WARNING,
                     log_to_driver=False, _system_config={"enable_metrics_collection": False})
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.remote = {fn: ray.remote(num_cpus=1, max_retries=max_retries)(fn)
                       for fn in (run_slice, score_model, score_models)}
        self.pending: dict[Any, Any] = {}

    def submit(self, token: Any, fn: Callable[..., Any], *args: Any) -> None:
        self.pending[self.remote[fn].remote(*args)] = token

    def in_flight(self) -> int:
        return len(self.pending)

    def next_done(self) -> tuple[Any, Any]:
        [ref], _ = self.ray.wait(list(self.pending), num_returns=1)
        token = self.pending.pop(ref)
        return token, self.ray.get(ref)

    def close(self) -> None:
        self.ray.shutdown()


# --------------------------------------------------------------------------------------------------
# Cost known before it is paid: calibration on this machine, estimate, and the measured cost
# --------------------------------------------------------------------------------------------------


def _cache_file() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tdec" / "calibration.json"


def calibrate(train_cfg: TrainConfig, algo_cfg: AlgoConfig, act_steps: int = 400,
              learn_steps: int = 400) -> dict[str, float]:
    """CPU seconds per env step on this machine, acting only (``act_s``) and acting + learning (``learn_s``).

    A few hundred steps of the real learner on its world at 1 thread: evaluation episodes for act_s;
    training steps with updates from the first batch on (half at the start of the exploration
    schedule, half near its end: distillation changes phase there) for learn_s; and one save + load
    of checkpoint and replay (``slice_s``, the fixed cost of a slice).
    """
    import torch

    from tdec_policy.core.rollout import episode_seed, evaluate
    from tdec_policy.core.train import build_run, load_run, save_run

    torch.set_num_threads(1)
    algo_cfg = from_dict(AlgoConfig, to_dict(algo_cfg))
    algo_cfg.learning_starts = algo_cfg.batch_size
    learn_steps = max(learn_steps, on_policy_cycle(train_cfg, algo_cfg))
    run = build_run(train_cfg, algo_cfg)
    episodes = math.ceil(act_steps / run.runner.max_steps)
    start = time.process_time()
    evaluate(run.eval_runner, episodes)  # acting only, T steps each
    act_s = (time.process_time() - start) / (episodes * run.runner.max_steps)
    episode = 0
    while run.learner.env_steps < algo_cfg.batch_size:  # fill one batch: updates start after it
        run.runner.run_episode(episode_seed(0, episode), explore=True, train=True)
        episode += 1
    elapsed, steps = 0.0, 0
    for progress in (0.25, 0.75):
        run.learner.set_progress(progress)
        run.learner.begin_episode(int(progress * train_cfg.episodes))
        first, start = run.learner.env_steps, time.process_time()
        while run.learner.env_steps - first < learn_steps // 2:
            run.runner.run_episode(episode_seed(0, episode), explore=True, train=True)
            episode += 1
        elapsed += time.process_time() - start
        steps += run.learner.env_steps - first
    with tempfile.TemporaryDirectory(prefix="tdec-calibrate-") as tmp:
        start = time.process_time()
        save_run(run, Path(tmp), with_replay=True)
        load_run(tmp, with_replay=True)
        slice_s = time.process_time() - start
    return {"act_s": act_s, "learn_s": elapsed / steps, "slice_s": slice_s}


def on_policy_cycle(train_cfg: TrainConfig, algo_cfg: AlgoConfig) -> int:
    """Env steps that hold two updates of an on-policy learner (0 for the others, which update every step).

    An on-policy learner (mappo) updates once per rollout, so its cost per step is only measured over
    whole rollouts: each of :func:`calibrate`'s two halves must contain one.
    """
    from tdec_policy.core.algos import algo_info

    if not algo_info(train_cfg.algo).on_policy:
        return 0
    return 2 * (algo_cfg.ppo_rollout_steps + max(train_cfg.max_steps, 1))


def calibration(sweep: Sweep, algo: str, refresh: bool = False) -> dict[str, float]:
    """:func:`calibrate` for ``algo`` on the sweep's world, cached per machine, simulation, algorithm and config
    (the budget aside: the cost of a step does not depend on it)."""
    train_cfg, algo_cfg = sweep.configs(algo, 1)
    config = {**to_dict(train_cfg), "episodes": None}
    digest = hashlib.sha256(json.dumps([config, to_dict(algo_cfg)], sort_keys=True).encode())
    key = f"{socket.gethostname()}/{sweep.sim}/{algo}/{digest.hexdigest()[:16]}"
    cache_file = _cache_file()
    cache = read_json(cache_file, {})
    if refresh or key not in cache:
        cache[key] = calibrate(train_cfg, algo_cfg)
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        write_json(cache_file, cache)
    return cache[key]


@dataclass
class RunState:
    """Where one run stands on the driver's disk."""

    algo: str
    seed: int
    slices: list[dict[str, Any]]
    finished: bool

    @property
    def episode(self) -> int:
        return int(self.slices[-1]["result"]["episode"]) if self.slices else 0


def run_states(sweep: Sweep) -> list[RunState]:
    """Every run of the sweep, as far as it got (completing an interrupted commit first)."""
    states = []
    for algo in sweep.algos:
        for seed in range(1, sweep.runs + 1):
            run_dir = sweep.run_dir(algo, seed)
            if run_dir.is_dir():
                finish_commit(run_dir)
            states.append(RunState(algo, seed, read_json(run_dir / SLICES, []), (run_dir / SUMMARY).is_file()))
    return states


def estimate(sweep: Sweep, states: list[RunState], refresh: bool = False) -> dict[str, Any]:
    """Environment steps and CPU-hours of what is left to do, from :func:`calibration`."""
    per_algo: dict[str, dict[str, Any]] = {}
    for algo in sweep.algos:
        train_cfg, algo_cfg = sweep.configs(algo, 1)
        cal = calibration(sweep, algo, refresh)
        steps_per_episode = train_cfg.max_steps  # every world here runs its T steps (no early termination)
        row = {"runs_to_do": 0, "train_steps": 0, "eval_steps": 0, "test_steps": 0, "cpu_seconds": 0.0,
               "calibration": cal}
        for state in (s for s in states if s.algo == algo and not s.finished):
            episodes = sweep.episodes - state.episode
            steps = episodes * steps_per_episode
            quiet = max(0, min(steps, algo_cfg.learning_starts - state.episode * steps_per_episode))
            evals = sweep.episodes // max(train_cfg.eval_interval, 1) - state.episode // max(train_cfg.eval_interval, 1)
            eval_steps = evals * train_cfg.eval_episodes * steps_per_episode if train_cfg.eval_interval > 0 else 0
            slices = math.ceil(episodes / sweep.slice_episodes())
            row["runs_to_do"] += 1
            row["train_steps"] += steps
            row["eval_steps"] += eval_steps
            row["cpu_seconds"] += (quiet * cal["act_s"] + (steps - quiet) * cal["learn_s"] + eval_steps * cal["act_s"]
                                   + slices * cal["slice_s"])
        mine = [s for s in states if s.algo == algo]
        selecting = [s for s in mine if sweep.select_trials > 0 and (not s.finished or _selection_needed(sweep, s))]
        to_select = len(selecting)
        models = sum(len(candidates(sweep, algo, s.seed)) if s.finished else 1 for s in selecting)
        done = read_json(sweep.out / algo / "test.json")
        to_test = (to_select > 0 or any(not s.finished for s in mine) or done is None
                   or (done["trials"], done.get("select_trials", 0)) != (sweep.test_trials, sweep.select_trials))
        row["test_steps"] = (models * sweep.select_trials + to_test * sweep.test_trials) * steps_per_episode
        row["cpu_seconds"] += row["test_steps"] * cal["act_s"] + (to_select + to_test) * cal["slice_s"]
        per_algo[algo] = row
    total_steps = sum(r["train_steps"] + r["eval_steps"] + r["test_steps"] for r in per_algo.values())
    cpu = sum(r["cpu_seconds"] for r in per_algo.values())
    return {"algorithms": per_algo, "env_steps": total_steps, "cpu_hours": cpu / 3600}


def format_estimate(sweep: Sweep, states: list[RunState], est: dict[str, Any], workers: int) -> str:
    done = sum(s.finished for s in states)
    partial = sum(not s.finished and s.episode > 0 for s in states)
    lines = [f"tdec reproduce: simulation {sweep.sim} ({sweep.scenario}), {sweep.budget_text()}",
             f"runs: {len(sweep.algos)} algorithms x {sweep.runs} runs (seeds 1-{sweep.runs}) = {len(states)}; "
             f"finished {done}, partly done {partial}, to do {len(states) - done}; slices of "
             f"{sweep.slice_episodes()} episodes",
             f"{'algorithm':<13} {'runs to do':>10} {'train steps':>12} {'eval steps':>11} {'pick+test':>11} "
             f"{'ms/step (act, learn)':>21} {'CPU-h':>7}"]
    for algo, r in est["algorithms"].items():
        cal = r["calibration"]
        lines.append(f"{algo:<13} {r['runs_to_do']:>10} {r['train_steps']:>12,} {r['eval_steps']:>11,} "
                     f"{r['test_steps']:>11,} {1e3 * cal['act_s']:>10.3f} {1e3 * cal['learn_s']:>10.3f} "
                     f"{r['cpu_seconds'] / 3600:>7.4f}")
    parallel = max(1, min(workers, len(states) - done))
    lines.append(f"total: {est['env_steps']:,} environment steps, estimated {est['cpu_hours']:.4f} CPU-hours "
                 f"(calibrated on {socket.gethostname()}, cache {_cache_file()}); about "
                 f"{est['cpu_hours'] / parallel:.4f} h of wall time on {workers} worker(s)")
    return "\n".join(lines)


def format_cost(cost: dict[str, Any]) -> str:
    """The sweep's closing line: estimate beside the CPU-hours it took, and the speed-up over serial."""
    est, took = cost["estimated_cpu_hours"], cost["cpu_hours"]
    error = 100 * (took - est) / est if est > 0 else float("nan")
    return (f"estimated {est:.4f} CPU-h, took {took:.4f} CPU-h ({error:+.0f} % from the estimate; target within "
            f"20 %); wall {cost['wall_hours']:.4f} h; speed-up over the same tasks one after another "
            f"{cost['speedup']:.2f}x on {cost['workers']} worker(s) (sum of task CPU times / wall; target >= "
            f"{0.9 * cost['workers']:.2f}x); by task wall times {cost['speedup_wall']:.2f}x")


# --------------------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------------------


def check_identity(sweep: Sweep) -> None:
    """A sweep directory holds one sweep: the same simulation, budget and overrides on every resume."""
    sweep.out.mkdir(parents=True, exist_ok=True)
    saved = read_json(sweep.out / "sweep.json")
    if saved is not None and saved != sweep.identity():
        raise SystemExit(f"tdec reproduce: {sweep.out} holds another sweep ({saved}); this one is "
                         f"{sweep.identity()}. Choose another --out.")
    write_json(sweep.out / "sweep.json", sweep.identity())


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


def _selection_needed(sweep: Sweep, state: RunState) -> bool:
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


def run_sweep(sweep: Sweep, pool: SerialPool | RayPool, estimated_cpu_hours: float,
              start: float | None = None) -> dict[str, Any]:
    """Train every unfinished run slice by slice, test each algorithm's best model; return the cost.

    ``start`` (a ``time.perf_counter()``) is when the sweep began, Ray's start-up included.
    """
    from tdec_policy.core.evaluate import SELECT_SEED_BASE, TEST_SEED_BASE

    start = time.perf_counter() if start is None else start
    states = {(s.algo, s.seed): s for s in run_states(sweep)}
    for state in states.values():  # trained to the end, but the driver stopped before writing the summary
        if not state.finished and state.episode >= sweep.episodes:
            write_json(sweep.run_dir(state.algo, state.seed) / SUMMARY, run_summary(sweep, state))
            state.finished = True
    ready: deque[tuple[str, Any]] = deque(("select", key) for key, s in states.items() if _selection_needed(sweep, s))
    ready.extend(("test", algo) for algo in sweep.algos if _test_needed(sweep, algo, states))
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
                pool.submit((kind, key), score_model, data, sweep.test_trials, TEST_SEED_BASE)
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
            if _selection_needed(sweep, state):  # short tasks first: their results arrive as runs finish
                ready.appendleft(("select", key))
            elif _test_needed(sweep, key[0], states):
                ready.appendleft(("test", key[0]))
        elif kind == "select":
            scored = [{"file": f, "record": r, "result": res}
                      for (f, r), res in zip(candidates(sweep, *key), out.pop("results"), strict=True)]
            write_json(sweep.run_dir(*key) / SELECTION,
                       {"algo": key[0], "seed": key[1], "trials": sweep.select_trials, "seed_base": SELECT_SEED_BASE,
                        "candidates": scored, **out})
            if _test_needed(sweep, key[0], states):
                ready.appendleft(("test", key[0]))
        else:
            seed, best, file = best_run(sweep, key)
            write_json(sweep.out / key / "test.json", {"algo": key, "seed": seed, "best": best, "file": file,
                                                       "trials": sweep.test_trials,
                                                       "select_trials": sweep.select_trials, "budget": sweep.budget,
                                                       "episodes": sweep.episodes, **out})
    wall = time.perf_counter() - start
    if failures:
        raise SystemExit("tdec reproduce: tasks failed (finished runs are kept; run the same command again to "
                         "continue):\n" + "\n".join(failures))
    return {"estimated_cpu_hours": estimated_cpu_hours, "cpu_hours": cpu_seconds / 3600, "wall_hours": wall / 3600,
            "tasks": tasks, "workers": pool.workers, "speedup": cpu_seconds / wall if wall > 0 else 0.0,
            "speedup_wall": wall_seconds / wall if wall > 0 else 0.0}


def _test_needed(sweep: Sweep, algo: str, states: dict[tuple[str, int], RunState]) -> bool:
    """All the algorithm's runs are finished and scored, and its picked model's test is missing or stale."""
    runs = [states[(algo, seed)] for seed in range(1, sweep.runs + 1)]
    if not all(s.finished for s in runs) or any(_selection_needed(sweep, s) for s in runs):
        return False
    done = read_json(sweep.out / algo / "test.json")
    seed, best, file = best_run(sweep, algo)
    if done is None:
        return True
    tested = (done["seed"], done["best"], done.get("file", "best.pt"), done["trials"], done.get("select_trials", 0))
    return tested != (seed, best, file, sweep.test_trials, sweep.select_trials)


def run_summary(sweep: Sweep, state: RunState) -> dict[str, Any]:
    """summary.json of a finished run: final and best evaluation, steps and cost."""
    last = state.slices[-1]["result"]
    return {
        "algo": state.algo, "seed": state.seed, "sim": sweep.sim, "scenario": sweep.scenario, "budget": sweep.budget,
        "episodes": sweep.episodes, "paper_episodes": sweep.paper_episodes, "env_steps": last["env_steps"],
        "final": {k: last[k] for k in ("episode", "success_rate", "mean_return", "task_returns")},
        "best": last["best"],
        "slices": len(state.slices),
        "cpu_seconds": sum(s["cpu_seconds"] for s in state.slices),
        "wall_seconds": sum(s["wall_seconds"] for s in state.slices),
        "hosts": sorted({s["host"] for s in state.slices}),
    }


# --------------------------------------------------------------------------------------------------
# Results: numbers, the table beside the paper's, the curves
# --------------------------------------------------------------------------------------------------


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


def _selection_score(sweep: Sweep, algo: str, seed: int) -> dict[str, Any] | None:
    """The run's best candidate over the selection trials (file, episode, success rate, mean return)."""
    selection = current_selection(sweep, algo, seed)
    if selection is None:
        return None
    pick = pick_of_run(selection["candidates"])
    return {"trials": selection["trials"], "file": pick["file"], "episode": pick["record"]["episode"],
            **{k: pick["result"][k] for k in ("success_rate", "mean_return")}}


def _test_is_current(sweep: Sweep, algo: str, seeds: list[int], test: dict[str, Any]) -> bool:
    """Whether test.json tests the model that the folder's finished runs pick now, by the test's rule."""
    trials = test.get("select_trials", 0)
    probe = Sweep(sweep.sim, [algo], len(seeds), sweep.budget, sweep.out, select_trials=trials)
    if seeds != list(range(1, len(seeds) + 1)):  # a gap in the seeds: the pick was not over these runs
        return False
    if trials > 0 and any(current_selection(probe, algo, seed) is None for seed in seeds):
        return False
    seed, _, file = best_run(probe, algo)
    return (seed, file) == (test["seed"], test.get("file", "best.pt"))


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
                     "current": _test_is_current(sweep, algo, [r["seed"] for r in runs], test),
                     **{k: t[k] for k in ("success_rate", "mean_return", "std_return", "task_returns")}}
        late = [late_score(sweep, r) for r in runs]
        algos[algo] = {
            "runs": [{"seed": r["seed"], "final": r["final"], "best": r["best"], "late": v,
                      "selection": _selection_score(sweep, algo, r["seed"])}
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

        scores = "; ".join(f"seed {seed} ({kind(sel)}, episode {sel['episode']:,}) "
                           + ("" if sel["success_rate"] is None else f"{100 * sel['success_rate']:.1f} %, ")
                           + f"{sel['mean_return']:.2f}" for seed, sel in scored)
        lines += ["", f"{algo}: picked seed {model['seed']}'s model of episode {model['episode']:,} "
                  f"(`{model['file']}`). Each run's candidates, its best model and its final model where the final "
                  f"evaluation ties the best one, over {trials:,} selection trials (success first where the world "
                  f"reports it, then mean return), the run's best candidate shown: {scores}."]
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


def eval_rows(run_dir: Path, name: str = "eval.csv") -> list[dict[str, str]]:
    """A run's eval.csv (or train.csv) rows without their wall_time (not a result), for comparisons."""
    with io.StringIO((run_dir / name).read_text()) as f:
        return [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the paper's protocol: E runs per algorithm, best models, 1,000-trial tests",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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
    from tdec_policy.core.algos import ALGORITHMS, check_config

    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    unknown = [a for a in algos if a not in ALGORITHMS]
    if not algos or unknown:
        raise SystemExit(f"tdec reproduce: unknown algorithm(s) {unknown}; choose from {', '.join(ALGORITHMS)}")
    try:
        overrides = parse_assignments(args.overrides)
    except ValueError as exc:
        raise SystemExit(f"tdec reproduce: --set {exc}") from None
    unread = sorted(k for k in overrides if k in {f.name for f in fields(AlgoConfig)}
                    and not any(k in ALGORITHMS[a].reads for a in algos))
    if unread:
        raise SystemExit(f"tdec reproduce: none of {', '.join(algos)} reads {', '.join(unread)}")
    banned = {"episodes", "seed", "algo", "scenario"} & set(overrides)
    if banned:
        raise SystemExit(f"tdec reproduce: {sorted(banned)} are the sweep's own (--budget, --runs, --algos, --sim)")
    if args.runs < 1 or args.budget <= 0 or args.test_trials < 1 or args.select_trials < 0:
        raise SystemExit("tdec reproduce: --runs, --budget and --test-trials must be positive, --select-trials "
                         "at least 0")
    sweep = Sweep(args.sim, algos, args.runs, args.budget, args.out, overrides, args.test_trials, args.slices,
                  args.select_trials)
    try:
        for algo in algos:  # a setting an algorithm cannot run with is refused before anything runs
            check_config(algo, sweep.configs(algo, 1)[1])
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"tdec reproduce: {exc}") from None
    return sweep


def cmd_reproduce(args: argparse.Namespace) -> int:
    sweep = sweep_from_args(args)
    states = run_states(sweep)
    est = estimate(sweep, states, refresh=args.recalibrate)
    serial = args.workers == 0
    planned_workers = 1 if serial else (args.workers or (os.cpu_count() or 1))
    print(format_estimate(sweep, states, est, planned_workers), flush=True)
    if args.dry_run:
        return 0
    check_identity(sweep)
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
