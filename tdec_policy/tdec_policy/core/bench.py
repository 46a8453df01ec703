"""Throughput benchmarks behind ``tdec bench``; each returns a plain dict that the CLI prints.

* :func:`update_times` -- one MADPG-TDec vs one MADPG gradient update (N = M), and their ratio.
* :func:`thread_comparison` -- the same update with 1 vs 2 torch threads.
* :func:`training_throughput` -- headless training (env step + acting + update at UTD 1) on
  navigation, and the projected wall time of a paper-budget run of simulation B.
* ``worlds`` -- headless world steps/s of the world with walls (random maps, 32 beams) at N = 4 and
  N = 8 beside B's at N = 3, in alternating blocks of one run (``tdec_sim.core.bench.world_rates``).

The ROS graph's figures live in the ros layer (``tdec_policy.ros.bench``, its own
``BENCHMARKS`` and ``format_results``); the ``tdec bench`` command composes both, so this module
never reaches up into ROS. More benchmarks plug in by adding a function that returns a dict and
listing it in :data:`BENCHMARKS`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from tdec_policy.core.algos import make_algo
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.rollout import EnvRunner, env_factory, episode_seed
from tdec_policy.core.spec import spec_from_env
from tdec_sim.core.bench import world_rates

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


def _best_cpu_ms(fn: Callable[[], Any], calls: int, rounds: int = 5) -> float:
    """CPU milliseconds per call of ``fn``: the best of ``rounds`` blocks of ``calls`` calls, after one warm-up."""
    fn()
    times = []
    for _ in range(rounds):
        start = time.process_time()
        for _ in range(calls):
            fn()
        times.append((time.process_time() - start) / calls)
    return 1e3 * min(times)


def _steer_all(steer: Callable, obs: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    return [steer(i, obs[i], rng) for i in range(len(obs))]


def team_sizes(sizes: tuple[int, ...] = (2, 3, 5, 8, 12), rollouts: int = 1, algo: str = "eppo_tdec",
               acts: int = 200) -> dict[str, Any]:
    """How cost grows with the team (issue 40): per team of N robots and N targets at the paper's density, the
    training steps (joint env steps, with acting, storing and the PPO updates) per CPU-second of ``algo``, and
    the acting time per joint step of its deployed forward (every robot, fixed order) beside the assign-and-steer
    controller's (``tdec reference --policy steer``, every robot). CPU time of this process, so other load on the
    machine slows the figures little; acting is the best of 5 blocks."""
    import math

    from tdec_policy.core.reference import steer_policy

    torch.set_num_threads(1)
    rows = []
    for n in sizes:
        make = env_factory("navigation", num_agents=n, max_steps=50,
                           env_kwargs=f'{{"half_extent": {round(math.sqrt(n / 3), 4)}}}')
        env = make()
        spec = spec_from_env(env, seed=0)
        _, cfg = paper_defaults("navigation")
        learner = make_algo(algo, spec, cfg, seed=0)
        runner = EnvRunner(env, spec, learner, 50)
        start, steps, e = time.process_time(), learner.env_steps, 0
        while learner.updates < rollouts:
            runner.run_episode(episode_seed(0, e), explore=True, train=True)
            e += 1
        train_rate = (learner.env_steps - steps) / (time.process_time() - start)
        obs_dict, _ = env.reset(seed=1)
        obs = np.stack([obs_dict[a] for a in spec.agents])
        layout = env.observation_layout()
        steer = steer_policy(layout)
        rng = np.random.default_rng(0)
        rows.append({"N": n, "train_steps_per_cpu_s": train_rate,
                     "robot_samples_per_cpu_s": train_rate * n,
                     "act_ms": _best_cpu_ms(functools.partial(learner.act, obs, explore=False), acts),
                     "act_explore_ms": _best_cpu_ms(functools.partial(learner.act, obs, explore=True), acts),
                     "steer_ms": _best_cpu_ms(functools.partial(_steer_all, steer, obs, rng), acts)})
    return {"algo": algo, "rollout_steps": cfg.ppo_rollout_steps, "rows": rows}


BENCHMARKS: dict[str, Callable[[], dict[str, Any]]] = {
    "updates": update_times,
    "threads": thread_comparison,
    "training": training_throughput,
    "team_sizes": team_sizes,
    "worlds": world_rates,
}


def format_results(results: dict[str, dict[str, Any]]) -> str:
    """Human-readable lines for the results of :data:`BENCHMARKS` (names it does not know are skipped)."""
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
    if "team_sizes" in results:
        t = results["team_sizes"]
        lines.append(f"{t['algo']} by team size (N robots = N targets, half_extent sqrt(N/3); CPU time; acting: one "
                     "joint step, every robot):")
        lines.append("  N   train steps/CPU-s  robot samples/CPU-s  act (fixed order)  act (exploring)  steer "
                     "controller")
        for r in t["rows"]:
            lines.append(f"  {r['N']:<3} {r['train_steps_per_cpu_s']:>17.0f}  {r['robot_samples_per_cpu_s']:>19.0f}"
                         f"  {r['act_ms']:>14.3f} ms  {r['act_explore_ms']:>12.3f} ms  {r['steer_ms']:>13.3f} ms")
    if "worlds" in results:
        lines.append("headless world steps/s with observations and rewards, random actions, resets included "
                     "(alternating blocks, one run):")
        for r in results["worlds"]["rows"]:
            what = "navigation (B)" if r["world"] == "navigation" else "obstacles (random maps, 32 beams)"
            lines.append(f"  {what:<34} N={r['N']}: {r['steps_per_s']:7.0f} steps/s  {r['ratio_to_b']:.2f}x B's")
    return "\n".join(lines)
