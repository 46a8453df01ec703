"""tdec's mappo_tdec side by side with BenchMARL's MAPPO, MADDPG and IPPO on one world (issue 23, point 3).

    export PYTHONPATH=scripts:tdec_policy:tdec_sim OMP_NUM_THREADS=1
    nice -n 10 /work/bm-venv/bin/python scripts/benchmarl_side_by_side.py train --world B \\
        --learners tdec mappo maddpg --steps 300000 --eval-every 30000 --test 100
    python scripts/benchmarl_side_by_side.py plot --world B          # the project venv (matplotlib)
    python scripts/benchmarl_side_by_side.py report --world B        # the tables of docs/benchmarl.md
    /work/bm-venv/bin/python scripts/benchmarl_side_by_side.py check --world B --test 20   # the wrapper is faithful

Worlds: B (tdec's ``navigation``), C (``dynamic_targets``) and vmas (VMAS's ``navigation`` through
scripts/vmas_navigation.py, with the agents' goals as sub-tasks). BenchMARL trains on a tdec world
through torchrl's PettingZooWrapper (:class:`TdecTask`, every robot in one group: shared parameters, as
tdec's learner) and on vmas through its own ``VmasTask.NAVIGATION`` (its yaml's settings are the adapter's;
its envs vectorised in one VMAS batch, as a BenchMARL user runs it), with BenchMARL's own default
hyper-parameters (its yaml files) but for the budget (``max_n_frames``), CPU devices, and no evaluation,
logging or checkpoints of its own. Every test runs on the same world object (the adapter for vmas).

Every learner trains in this one process, one after the other, for ``--steps`` environment steps (one
step of the joint world; BenchMARL's frames with all robots in one group). Whenever a learner's steps
pass a multiple of ``--eval-every`` its current policy is tested the way ``tdec eval`` tests a checkpoint:
deterministic actions (BenchMARL's ``ExplorationType.DETERMINISTIC``: the mean of MAPPO's and IPPO's
Gaussians, MADDPG's actor without its noise), on the raw tdec world, episodes seeded TEST_SEED_BASE + j,
return = sum over robots, sub-tasks and steps, success = the world's flag at the last step. The CPU
time of the curve is the process time spent training (environment steps included), the tests excluded.
Each learner's curve goes to ``--out/{world}_{learner}.json``; ``plot`` draws ``--out/{world}.png``.
``--variant NAME --label TEXT`` keeps a second tdec curve beside the first (``{world}_tdec-NAME.json``), e.g.
tdec's learner with ``--set`` overrides; ``plot`` and ``report`` take every curve in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "results" / "experiments" / "beside_benchmarl"
TDEC_SCENARIOS = {"B": "navigation", "C": "dynamic_targets", "O": "obstacles"}  # O: 4 robots, random maps (issue 40)
WORLDS = (*TDEC_SCENARIOS, "vmas")
LEARNERS = ("tdec", "mappo", "maddpg", "ippo", "mappognn")
LABELS = {"tdec": "tdec mappo_tdec", "mappo": "BenchMARL MAPPO", "maddpg": "BenchMARL MADDPG",
          "ippo": "BenchMARL IPPO", "mappognn": "BenchMARL MAPPO, GNN actor"}


def test_policy(world: str, act: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]], episodes: int,
                seed_base: int) -> dict[str, float]:
    """``act`` (observation dict to action dict, deterministic) on the test seeds, scored as tdec_policy's
    rollout.evaluate scores a checkpoint."""
    from benchmarl_tdec_task import make_world

    env = make_world(world)
    returns, successes = [], []
    for j in range(episodes):
        obs, _ = env.reset(seed=seed_base + j)
        total, infos = 0.0, {}
        for _ in range(env.max_steps):
            obs, _, terms, truncs, infos = env.step(act(obs))
            total += float(sum(np.sum(infos[a]["reward_vector"]) for a in env.possible_agents))
            if any(terms.values()) or any(truncs.values()) or not env.agents:
                break
        returns.append(total)
        successes.append(all(bool(infos[a].get("success")) for a in env.possible_agents))
    return {"mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
            "success_rate": float(np.mean(successes))}


class Curve:
    """Training CPU time (tests excluded) and the test results at every ``every`` environment steps."""

    def __init__(self, world: str, every: int, episodes: int, seed_base: int) -> None:
        self.world, self.every, self.episodes, self.seed_base = world, every, episodes, seed_base
        self.points: list[dict[str, float]] = []
        self.cpu = 0.0
        self.next = every
        self.partial: Path | None = None
        self._mark = time.process_time()

    def due(self, env_steps: int) -> bool:
        return env_steps >= self.next

    def record(self, env_steps: int, act: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]) -> None:
        self.cpu += time.process_time() - self._mark
        test = test_policy(self.world, act, self.episodes, self.seed_base)
        self.points.append({"env_steps": int(env_steps), "cpu_seconds": self.cpu, **test})
        while self.next <= env_steps:
            self.next += self.every
        print(f"  {env_steps:>8} steps  cpu {self.cpu:7.1f} s  return {test['mean_return']:8.2f}  "
              f"success {100 * test['success_rate']:5.1f} %", flush=True)
        if self.partial is not None:  # the curve so far, in case the run is stopped before its budget
            self.partial.write_text(json.dumps({"partial": True, "curve": self.points}, indent=1) + "\n")
        self._mark = time.process_time()


# ---- tdec's learner -------------------------------------------------------------------------------------

def train_tdec(world: str, steps: int, curve: Curve, seed: int, overrides: list[str],
               algo: str = "mappo_tdec") -> dict[str, Any]:
    """tdec's ``algo`` (mappo_tdec; eppo_tdec on O), trained episode by episode as tdec_policy.core.train.train
    does, tested between episodes."""
    import torch

    from tdec_policy.core.config import apply_overrides, paper_defaults, parse_assignments, to_dict
    from tdec_policy.core.rollout import episode_seed
    from tdec_policy.core.train import build_run

    scenario = TDEC_SCENARIOS.get(world, "user")
    train_cfg, algo_cfg = paper_defaults(scenario)
    sets = list(overrides)
    if world == "vmas":
        train_cfg.env, train_cfg.max_steps = "vmas_navigation:make_env", 100
        sets.append("ppo_sort_inputs=false")
    train_cfg, algo_cfg = apply_overrides(train_cfg, algo_cfg, parse_assignments(sets))
    train_cfg.algo, train_cfg.seed = algo, seed
    torch.set_num_threads(1)
    run = build_run(train_cfg, algo_cfg)
    learner = run.learner
    # The schedule's horizon: episodes of the world's length that fill the budget (mappo has no schedule).
    episodes = -(-steps // (run.spec.max_steps or train_cfg.max_steps))
    agents = run.spec.agents

    def act(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if hasattr(learner, "bind_team"):  # eppo: act in the test world's team (no training-only blocks)
            learner.bind_team(run.eval_runner.spec)
        a = learner.act(np.stack([np.asarray(obs[x], np.float32) for x in agents]), False)
        return run.eval_runner.adapter.to_env(a)

    while learner.env_steps < steps:
        learner.begin_episode(run.episode)
        learner.set_progress(run.episode / episodes)
        run.runner.run_episode(episode_seed(seed, run.episode), explore=True, train=True)
        run.episode += 1
        if curve.due(learner.env_steps) or learner.env_steps >= steps:
            curve.record(learner.env_steps, act)
    return {"algo": algo, "episodes": run.episode, "overrides": sets, "algo_config": to_dict(algo_cfg)}


# ---- BenchMARL -----------------------------------------------------------------------------------------

def train_benchmarl(world: str, algo: str, steps: int, curve: Curve, seed: int, frames_per_batch: int,
                    run_dir: Path) -> dict[str, Any]:
    """BenchMARL's ``algo`` with its default yaml configs for ``steps`` frames, tested after each batch
    that passes a test point."""
    import dataclasses

    import torch
    from benchmarl.algorithms import IppoConfig, MaddpgConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    torch.set_num_threads(1)
    algo_config = {"mappo": MappoConfig, "maddpg": MaddpgConfig, "ippo": IppoConfig,
                   "mappognn": MappoConfig}[algo].get_from_yaml()
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames, cfg.max_n_iters = steps, None
    if frames_per_batch:  # BenchMARL's default is 6000 frames per batch for both kinds
        cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = frames_per_batch
    cfg.evaluation, cfg.render, cfg.loggers, cfg.create_json = False, False, [], False
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    cfg.save_folder = str(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)

    from benchmarl_tdec_task import TdecTask, TestCallback

    if world == "vmas":  # BenchMARL's own VMAS task (its yaml: the adapter's settings), vectorised as its users run it
        from benchmarl.environments import VmasTask

        task = VmasTask.NAVIGATION.get_from_yaml()
    else:
        task = TdecTask(name=f"tdec_{world}".upper(), config={"world": world})
    if algo == "mappognn":  # BenchMARL's GNN (its yaml: GraphConv over every robot, a full graph) as the actor
        from benchmarl.models.gnn import GnnConfig

        model_config = GnnConfig.get_from_yaml()
    else:
        model_config = MlpConfig.get_from_yaml()
    experiment = Experiment(task=task, algorithm_config=algo_config, model_config=model_config,
                            critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=cfg,
                            callbacks=[TestCallback(curve, steps)])
    experiment.run()
    keys = ("max_n_frames", "on_policy_collected_frames_per_batch", "on_policy_n_envs_per_worker",
            "on_policy_n_minibatch_iters", "on_policy_minibatch_size", "off_policy_collected_frames_per_batch",
            "off_policy_n_envs_per_worker", "off_policy_n_optimizer_steps", "off_policy_train_batch_size",
            "off_policy_memory_size", "gamma", "lr", "polyak_tau", "exploration_anneal_frames")
    return {"algo": f"benchmarl {algo}", "algorithm_config": dataclasses.asdict(algo_config),
            "experiment_config": {k: getattr(cfg, k) for k in keys},
            "model": ({"num_cells": list(model_config.num_cells)} if algo != "mappognn" else
                      {"gnn": str(model_config.gnn_class.__name__), "topology": model_config.topology})}


def mark_stopped(path: Path, reason: str) -> None:
    """Keep a learner's curve so far (``partial``) with why its training stopped, so the figure and the
    tables show it and the other learners still run."""
    run = json.loads(path.read_text()) if path.is_file() else {"partial": True, "curve": []}
    path.write_text(json.dumps({**run, "partial": True, "stopped": reason}, indent=1) + "\n")


def train(args: argparse.Namespace) -> None:
    from tdec_policy.core.seeds import TEST_SEED_BASE

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    args.out.mkdir(parents=True, exist_ok=True)
    for learner in args.learners:
        print(f"{args.world} {learner}: {args.steps} env steps, a test of {args.test} episodes every "
              f"{args.eval_every}", flush=True)
        curve = Curve(args.world, args.eval_every, args.test, TEST_SEED_BASE)
        name = f"{learner}-{args.variant}" if args.variant else learner
        path = args.out / f"{args.world}_{name}.json"
        curve.partial = path
        path.write_text(json.dumps({"partial": True, "curve": []}) + "\n")  # this run replaces an earlier one
        start = time.process_time()
        try:
            if learner == "tdec":
                meta = train_tdec(args.world, args.steps, curve, args.seed, args.set, args.tdec_algo)
            else:
                meta = train_benchmarl(args.world, learner, args.steps, curve, args.seed, args.frames_per_batch,
                                       args.runs / f"{args.world}_{learner}")
        except Exception as error:  # e.g. a diverged policy's NaN actions, which the world refuses
            mark_stopped(path, f"{type(error).__name__}: {error}")
            print(f"{path}: stopped before its budget ({type(error).__name__}: {error}); the next learner runs",
                  flush=True)
            continue
        final = curve.points[-1]
        summary = {
            "world": args.world, "learner": learner, "label": args.label or LABELS[learner], "seed": args.seed,
            "steps_budget": args.steps, "test_episodes": args.test, "test_seed_base": TEST_SEED_BASE,
            "cpu_seconds_train": curve.cpu, "cpu_seconds_total": time.process_time() - start,
            "steps_per_cpu_second": final["env_steps"] / curve.cpu, "final": final, "curve": curve.points,
            "torch_threads": 1, "host": os.uname().nodename, **meta,
        }
        path.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"{path}: {final['env_steps']} steps in {curve.cpu:.1f} CPU-s "
              f"({summary['steps_per_cpu_second']:.0f} steps/CPU-s), return {final['mean_return']:.2f}, "
              f"success {100 * final['success_rate']:.1f} %", flush=True)


# ---- the figure and the tables ------------------------------------------------------------------------

def load_runs(out: Path, world: str) -> dict[str, dict[str, Any]]:
    """Every curve of ``world`` in ``out`` by name (``tdec``, ``tdec-<variant>``, ``mappo``...; a stopped run
    marked by its ``partial`` flag), each with its ``label``."""
    runs = {}
    for path in sorted(out.glob(f"{world}_*.json")):
        name = path.stem.removeprefix(f"{world}_")
        if name.split("-")[0] not in LEARNERS:
            continue
        run = json.loads(path.read_text())
        run.setdefault("label", LABELS.get(name, name))
        runs[name] = run
    if not runs:
        raise SystemExit(f"no {world}_*.json in {out}")
    return dict(sorted(runs.items(), key=lambda item: LEARNERS.index(item[0].split("-")[0])))


def at_cpu(curve: list[dict[str, float]], cpu: float) -> dict[str, float] | None:
    """The learner's last test taken within ``cpu`` training CPU-seconds (None before its first)."""
    done = [p for p in curve if p["cpu_seconds"] <= cpu]
    return done[-1] if done else None


def lead(tdec: dict[str, float] | None, other: dict[str, float]) -> str:
    """tdec's test minus the other learner's: return, success points, and the steps tdec's test was at."""
    if tdec is None:
        return "no test yet"
    return (f"{tdec['mean_return'] - other['mean_return']:+.1f}, "
            f"{100 * (tdec['success_rate'] - other['success_rate']):+.0f} pts ({tdec['env_steps']:,} steps)")


def report(args: argparse.Namespace) -> None:
    """Markdown tables: each learner's speed and tests, and tdec against each BenchMARL learner at the same
    environment steps and at the same training CPU time."""
    runs = load_runs(args.out, args.world)
    print("| learner | env steps | training CPU-s | steps per CPU-s | final test: return (std), success | "
          "best test: return, success (at steps) |")
    print("|---|---|---|---|---|---|")
    for run in runs.values():
        curve = run["curve"]
        if not curve:
            print(f"| {run['label']} (stopped before its first test: {run.get('stopped', '?')}) | | | | | |")
            continue
        final = curve[-1]
        best = max(curve, key=lambda p: (p["success_rate"], p["mean_return"]))
        stopped = f" (stopped: {run['stopped'].split(':')[0]})" if run.get("stopped") else ""
        print(f"| {run['label']}{' (partial)' if run.get('partial') else ''}{stopped} "
              f"| {final['env_steps']:,} | {final['cpu_seconds']:.0f} "
              f"| {final['env_steps'] / final['cpu_seconds']:.0f} "
              f"| {final['mean_return']:.1f} ({final['std_return']:.1f}), {100 * final['success_rate']:.0f} % "
              f"| {best['mean_return']:.1f}, {100 * best['success_rate']:.0f} % ({best['env_steps']:,}) |")
    for ours in [name for name in runs if name.split("-")[0] == "tdec"]:
        tdec = runs[ours]["curve"]
        for learner, run in runs.items():
            if learner.split("-")[0] == "tdec":
                continue
            print(f"\n{runs[ours]['label']} against {run['label']}: return and success differences (tdec minus "
                  "it), at the same steps | at the same training CPU time (each learner's last test within it)")
            print("| its test at steps | CPU-s | its return, success | tdec at the same steps | "
                  "tdec within the same CPU-s |")
            print("|---|---|---|---|---|")
            for point in run["curve"]:
                same_steps = min(tdec, key=lambda p: abs(p["env_steps"] - point["env_steps"]))
                same_cpu = at_cpu(tdec, point["cpu_seconds"])
                print(f"| {point['env_steps']:,} | {point['cpu_seconds']:.0f} | {point['mean_return']:.1f}, "
                      f"{100 * point['success_rate']:.0f} % | {lead(same_steps, point)} | {lead(same_cpu, point)} |")


def plot(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = load_runs(args.out, args.world)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for run in runs.values():
        run["label"] += " (stopped before its budget)" if run.get("partial") else ""
        steps = [p["env_steps"] for p in run["curve"]]
        cpu = [p["cpu_seconds"] / 60 for p in run["curve"]]
        for row, key, scale in ((0, "mean_return", 1), (1, "success_rate", 100)):
            y = [scale * p[key] for p in run["curve"]]
            axes[row, 0].plot(steps, y, marker=".", label=run["label"])
            axes[row, 1].plot(cpu, y, marker=".", label=run["label"])
    for col, xlabel in ((0, "environment steps"), (1, "training CPU-minutes (1 thread, tests excluded)")):
        axes[1, col].set_xlabel(xlabel)
    axes[0, 0].set_ylabel("test return (sum over robots, tasks, steps)")
    axes[1, 0].set_ylabel("test success (%)")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 1].legend(fontsize=8)
    fig.suptitle(f"world {args.world}: deterministic tests of {args.test} episodes on tdec's test seeds, "
                 f"one training seed per learner")
    fig.tight_layout()
    path = args.out / f"{args.world}.png"
    fig.savefig(path, dpi=110)
    print(path)


def check(args: argparse.Namespace) -> None:
    """The wrapper check of docs/benchmarl.md: the steer controller through BenchMARL's task and on tdec's world."""
    from benchmarl_tdec_task import check_wrapper

    from tdec_policy.core.seeds import TEST_SEED_BASE

    if args.world not in TDEC_SCENARIOS:  # vmas trains BenchMARL on its own VmasTask, not through this wrapper
        raise SystemExit(f"check: one of {', '.join(TDEC_SCENARIOS)} (the worlds BenchMARL reaches through TdecTask)")
    rows = check_wrapper(args.world, args.test, TEST_SEED_BASE)
    for seed, wrapped, direct, diff in rows:
        print(f"seed {seed}: through the wrapper {wrapped:9.3f}, tdec's world {direct:9.3f}, "
              f"largest observation difference {diff:.1e}")
    worst = max(abs(w - d) for _, w, d, _ in rows)
    print(f"{args.world}: {len(rows)} episodes, largest return difference {worst:.1e}")
    if worst > 1e-3:
        raise SystemExit(1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("train", "plot", "report", "check"))
    p.add_argument("--world", choices=WORLDS, default="B")
    p.add_argument("--learners", nargs="+", choices=LEARNERS, default=["tdec", "mappo", "maddpg"])
    p.add_argument("--steps", type=int, default=300_000, help="environment steps per learner")
    p.add_argument("--eval-every", type=int, default=30_000, help="environment steps between tests")
    p.add_argument("--test", type=int, default=100, help="test episodes (seeds TEST_SEED_BASE + j)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--frames-per-batch", type=int, default=0,
                   help="BenchMARL's collected frames per batch (0: its default, 6000)")
    p.add_argument("--set", action="append", default=[], help="tdec learner override KEY=VALUE")
    p.add_argument("--tdec-algo", default="mappo_tdec", help="tdec's learner (eppo_tdec on O: issue 40)")
    p.add_argument("--variant", default="", help="a second tdec curve's name: writes {world}_tdec-VARIANT.json")
    p.add_argument("--label", default="", help="the legend's label for this curve (default: the learner's)")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--runs", type=Path, default=Path("/tmp/benchmarl_runs"),
                   help="BenchMARL's save folders (nothing is kept there)")
    args = p.parse_args()
    if args.variant and (args.learners != ["tdec"] or "-" in args.variant or "/" in args.variant):
        p.error("--variant names a second tdec curve: use it with --learners tdec and a name without '-' or '/'")
    {"train": train, "plot": plot, "report": report, "check": check}[args.command](args)


if __name__ == "__main__":
    main()
