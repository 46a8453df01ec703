"""Cost known before it is paid: the per-step cost calibrated on this machine (cached), the estimate of
what a sweep has left to do, and the closing line beside the cost it took."""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from tdec_policy.core.config import AlgoConfig, TrainConfig, from_dict, to_dict
from tdec_policy.core.reproduce.folder import RunState, Sweep, read_json, write_json
from tdec_policy.core.reproduce.selection import candidates, selection_needed, test_needed


def _cache_file() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tdec" / "calibration.json"


CALIBRATION_REPEATS = 3


def calibrate(train_cfg: TrainConfig, algo_cfg: AlgoConfig, act_steps: int = 400,
              learn_steps: int = 400) -> dict[str, float]:
    """CPU seconds per env step on this machine, acting only (``act_s``) and acting + learning (``learn_s``):
    each the median of ``CALIBRATION_REPEATS`` measurements (:func:`measure_step_cost`).

    One measurement is seconds long and swings with what else the machine runs: C's mappo_tdec
    measured 0.67-1.05 ms per learning step against 0.71 in its sweep's slices (2 workers on 2 cores),
    and a single 1.05 overestimated the sweep by half; the median of three read 0.76.
    """
    runs = [measure_step_cost(train_cfg, algo_cfg, act_steps, learn_steps) for _ in range(CALIBRATION_REPEATS)]
    return {key: statistics.median(run[key] for run in runs) for key in runs[0]}


def measure_step_cost(train_cfg: TrainConfig, algo_cfg: AlgoConfig, act_steps: int,
                      learn_steps: int) -> dict[str, float]:
    """One measurement of :func:`calibrate`'s costs.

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


@functools.cache
def code_digest() -> str:
    """A digest of the ROS-free core's source (tdec_sim.core, tdec_policy.core): what a step costs."""
    import tdec_policy.core
    import tdec_sim.core

    digest = hashlib.sha256()
    for package in (tdec_sim.core, tdec_policy.core):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def calibration(sweep: Sweep, algo: str, refresh: bool = False) -> dict[str, float]:
    """:func:`calibrate` for ``algo`` on the sweep's world, cached per machine, simulation, algorithm, config
    (the budget aside: the cost of a step does not depend on it) and core code.

    The code is in the key because a change to it changes what a step costs: a mappo_tdec calibration
    cached sessions and code changes earlier overestimated its sweep by 42 % (0.0858 against 0.0501
    CPU-h measured); calibrated again on the same machine, 0.0499-0.0547.
    """
    train_cfg, algo_cfg = sweep.configs(algo, 1)
    config = {**to_dict(train_cfg), "episodes": None}
    digest = hashlib.sha256(json.dumps([config, to_dict(algo_cfg)], sort_keys=True).encode())
    key = f"{socket.gethostname()}/{sweep.sim}/{algo}/{digest.hexdigest()[:16]}/{code_digest()}"
    cache_file = _cache_file()
    cache = read_json(cache_file, {})
    if refresh or key not in cache:
        cache[key] = calibrate(train_cfg, algo_cfg)
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        write_json(cache_file, cache)
    return cache[key]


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
        selecting = [s for s in mine if sweep.select_trials > 0 and (not s.finished or selection_needed(sweep, s))]
        to_select = len(selecting)
        models = sum(len(candidates(sweep, algo, s.seed)) if s.finished else 1 + sweep.select_final
                     for s in selecting)
        # once every run is finished and scored, test_needed says whether test.json is missing, of an earlier
        # pick, or by another rule (trials, selection trials, select_final)
        to_test = (to_select > 0 or any(not s.finished for s in mine)
                   or test_needed(sweep, algo, {(s.algo, s.seed): s for s in mine}))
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
    error = (f"{100 * (took - est) / est:+.0f} % from the estimate; target within 20 %" if est > 0
             else "nothing was estimated to do")
    return (f"estimated {est:.4f} CPU-h, took {took:.4f} CPU-h ({error}); wall {cost['wall_hours']:.4f} h; "
            f"speed-up over the same tasks one after another {cost['speedup']:.2f}x on {cost['workers']} "
            f"worker(s) (sum of task CPU times / wall; target >= {0.9 * cost['workers']:.2f}x); by task wall "
            f"times {cost['speedup_wall']:.2f}x")
