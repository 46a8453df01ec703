"""Throughput benchmarks behind ``tdec bench``; each returns a plain dict that the CLI prints.

* :func:`update_times` -- one MADPG-TDec vs one MADPG gradient update (N = M), and their ratio.
* :func:`thread_comparison` -- the same update with 1 vs 2 torch threads.
* :func:`training_throughput` -- headless training (env step + acting + update at UTD 1) on
  navigation, and the projected wall time of a paper-budget run of simulation B.

* :func:`ros_graph` -- the ROS 2 graph's lockstep steps/s and action round trip
  (:mod:`tdec_policy.ros.bench`).
* :func:`ros_training` -- the graph's training throughput (world + 3 agents + trainer, UTD 1)
  beside headless training, and :func:`ros_soak` -- 100,000 lockstep steps with a bystander reader
  suspended for 30 s in the middle (``tdec bench --only soak``).
* :func:`ros_fleets` -- transitions learned per second by one trainer fed by 1 and by 2 fleets
  (``tdec bench --only fleets``).

More benchmarks plug in by adding a function that returns a dict and listing it in
:data:`BENCHMARKS`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from tdec_policy.core.algos import make_algo
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.rollout import EnvRunner, env_factory, episode_seed
from tdec_policy.core.spec import spec_from_env

PAPER_B_STEPS = 20_000 * 50  # Table III: 20,000 episodes of T = 50 steps


def _filled_learner(algo: str, num_agents: int, batch: int, hidden: tuple[int, ...], transitions: int = 2048):
    """A learner on navigation's spec whose replay holds random transitions."""
    env = env_factory("navigation", num_agents=num_agents)()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("navigation")
    cfg.batch_size, cfg.hidden_sizes = batch, hidden
    learner = make_algo(algo, spec, cfg, seed=0)
    rng = np.random.default_rng(0)
    n, d, a, m = spec.num_agents, spec.obs_dim, spec.act_dim, spec.num_tasks
    for _ in range(transitions):
        learner.add_transition(
            rng.normal(size=(n, d)), rng.uniform(-1, 1, (n, a)), rng.normal(size=(n, m)),
            rng.normal(size=(n, d)), rng.uniform(-1, 1, (n, a)), np.zeros(n),
        )
    return learner


def _time_updates(learners: dict[str, Any], iters: int, rounds: int = 6) -> dict[str, float]:
    """Best-of-``rounds`` mean milliseconds per update for each learner, the learners taking turns.

    Alternating short blocks gives both the same machine state (frequency, other load), so their
    ratio is measured in one run; the minimum per learner filters the blocks that other load hit.
    """
    for learner in learners.values():
        for _ in range(min(100, iters)):
            learner.update()
    best = dict.fromkeys(learners, float("inf"))
    for _ in range(rounds):
        for name, learner in learners.items():
            start = time.perf_counter()
            for _ in range(iters):
                learner.update()
            best[name] = min(best[name], (time.perf_counter() - start) / iters)
    return {name: 1e3 * seconds for name, seconds in best.items()}


def update_times(sizes: tuple[int, ...] = (3, 4), batch: int = 64, hidden: tuple[int, ...] = (32, 32),
                 iters: int = 200) -> dict[str, Any]:
    """Milliseconds per update of madpg_tdec (M = N sub-critics) and madpg, and their ratio."""
    torch.set_num_threads(1)
    rows = []
    for n in sizes:
        ms = _time_updates({algo: _filled_learner(algo, n, batch, hidden) for algo in ("madpg_tdec", "madpg")}, iters)
        rows.append({"N": n, "M": n, "madpg_tdec_ms": ms["madpg_tdec"], "madpg_ms": ms["madpg"],
                     "ratio": ms["madpg_tdec"] / ms["madpg"]})
    return {"batch": batch, "hidden": list(hidden), "rows": rows}


def thread_comparison(n: int = 3, iters: int = 300) -> dict[str, Any]:
    """Update time of madpg_tdec with 1 and 2 intra-op threads (why training pins 1)."""
    before = torch.get_num_threads()
    out = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            learner = {"madpg_tdec": _filled_learner("madpg_tdec", n, 64, (32, 32))}
            out[f"threads_{threads}_ms"] = _time_updates(learner, iters, rounds=3)["madpg_tdec"]
    finally:
        torch.set_num_threads(before)
    return out


def training_throughput(num_agents: int = 3, episodes: int = 12, algo: str = "madpg_tdec") -> dict[str, Any]:
    """Headless training steps/s on navigation (UTD 1, Table III sizes) and the paper-B projection.

    The learner starts updating after one batch, so nearly every timed step includes an update.
    """
    torch.set_num_threads(1)
    make = env_factory("navigation", num_agents=num_agents, max_steps=50)
    env = make()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("navigation")
    cfg.learning_starts = cfg.batch_size
    learner = make_algo(algo, spec, cfg, seed=0)
    runner = EnvRunner(env, spec, learner, 50)
    runner.run_episode(episode_seed(0, 0), explore=True, train=True)  # warm-up, fills one batch
    start, steps = time.perf_counter(), learner.env_steps
    for e in range(1, episodes + 1):
        runner.run_episode(episode_seed(0, e), explore=True, train=True)
    elapsed = time.perf_counter() - start
    rate = (learner.env_steps - steps) / elapsed
    return {
        "algo": algo,
        "num_agents": num_agents,
        "steps_per_s": rate,
        "ms_per_step": 1e3 / rate,
        "paper_b_minutes": PAPER_B_STEPS / rate / 60.0,
    }


def ros_graph() -> dict[str, Any]:
    """Lockstep steps/s of the ROS graph (N = 3, 8) beside the headless core, and the action round trip."""
    from tdec_policy.ros.bench import ros_figures

    return ros_figures()


def ros_training() -> dict[str, Any]:
    """Transitions learned per second by the ROS graph beside headless training (the same run)."""
    from tdec_policy.ros.bench import training_figures

    return training_figures()


def ros_fleets() -> dict[str, Any]:
    """Transitions learned per second by one trainer fed by 1 and by 2 fleets (world + 3 agents each)."""
    from tdec_policy.ros.bench import fleet_training

    return fleet_training()


def ros_soak() -> dict[str, Any]:
    """100,000 lockstep steps of the training graph with a bystander stopped for 30 s mid-run."""
    from tdec_policy.ros.bench import soak

    return soak()


BENCHMARKS: dict[str, Callable[[], dict[str, Any]]] = {
    "updates": update_times,
    "threads": thread_comparison,
    "training": training_throughput,
    "ros_graph": ros_graph,
    "ros_training": ros_training,
    "fleets": ros_fleets,
    "soak": ros_soak,
}


def format_results(results: dict[str, dict[str, Any]]) -> str:
    """Human-readable lines for the results of :data:`BENCHMARKS`."""
    lines = []
    if "updates" in results:
        u = results["updates"]
        lines.append(f"update time (batch {u['batch']}, hidden {u['hidden']}, 1 thread):")
        for r in u["rows"]:
            lines.append(f"  N=M={r['N']}: madpg_tdec {r['madpg_tdec_ms']:.3f} ms  madpg {r['madpg_ms']:.3f} ms"
                         f"  ratio {r['ratio']:.2f}x")
    if "threads" in results:
        t = results["threads"]
        lines.append(f"madpg_tdec update, 1 thread {t['threads_1_ms']:.3f} ms vs 2 threads {t['threads_2_ms']:.3f} ms")
    if "training" in results:
        t = results["training"]
        lines.append(f"training {t['algo']} on navigation N={t['num_agents']} (UTD 1): {t['steps_per_s']:.0f} steps/s"
                     f" ({t['ms_per_step']:.3f} ms/step)")
        lines.append(f"projected paper-budget simulation B run (20,000 x 50 steps): {t['paper_b_minutes']:.1f} min")
    if "ros_graph" in results:
        from tdec_policy.ros.bench import format_ros_figures

        lines += format_ros_figures(results["ros_graph"])
    if "ros_training" in results:
        from tdec_policy.ros.bench import format_training_figures

        lines += format_training_figures(results["ros_training"])
    if "fleets" in results:
        from tdec_policy.ros.bench import format_fleet_training

        lines += format_fleet_training(results["fleets"])
    if "soak" in results:
        from tdec_policy.ros.bench import format_soak

        lines += format_soak(results["soak"])
    return "\n".join(lines)
