"""Hand-written reference policies for B and C, so that a learned return has a floor and a yardstick.

* ``random``: uniform actions in [-1, 1]^2, the floor.
* ``steer``: assign and steer. Each robot reads its own observation only (decentralised, the same
  inputs as a learned actor): it rebuilds every robot's and target's position relative to itself,
  solves the robot-to-target assignment of least total distance (Hungarian method), and steers to
  its target with a PD force ``kp (T - A) + kd (v_T - v)`` (``v_T`` is 0 on B; C observes the
  targets' velocities). Every robot solves the same assignment problem (up to float32 rounding of
  its observation), so they agree on it; the tests check that along whole episodes.

``tdec reference --scenario S --policy P`` scores one on the test seeds of ``tdec eval``, so its
numbers sit beside the best models' tests in ``results/``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from tdec_policy.core.spec import REWARD_VECTOR_KEY
from tdec_policy.core.steering import STEER_KD, STEER_KP, assignment, observation_fields, steer_to
from tdec_sim.core.scenarios import make_env

Policy = Callable[[int, np.ndarray, np.random.Generator], np.ndarray]
REFERENCE_SCENARIOS = ("navigation", "dynamic_targets")


def steer_policy(layout: list[tuple[str, int]], kp: float = STEER_KP, kd: float = STEER_KD) -> Policy:
    """The assign-and-steer controller for an environment with this observation layout."""
    def act(robot: int, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        f = observation_fields(layout, obs)
        k = assignment(robot, obs, layout)[robot]
        if k < 0:  # more robots than targets: this one has none, so it holds still
            return np.clip(-kd * f["own_velocity"][0], -1.0, 1.0)
        return steer_to(f, k, kp, kd)
    return act


def random_policy(layout: list[tuple[str, int]]) -> Policy:
    def act(robot: int, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, 2)
    return act


POLICIES: dict[str, Callable[[list[tuple[str, int]]], Policy]] = {"random": random_policy, "steer": steer_policy}


def evaluate_reference(scenario: str, policy: str, episodes: int, seed_base: int | None = None,
                       **env_kwargs: Any) -> dict[str, Any]:
    """Mean return (summed over robots and tasks, as ``tdec eval``), per-task returns and success rate
    of a reference policy over ``episodes`` episodes on seeds ``seed_base + j`` (default: the test seeds)."""
    from tdec_policy.core.seeds import TEST_SEED_BASE

    if scenario not in REFERENCE_SCENARIOS:
        raise ValueError(f"reference policies need robots and targets: {', '.join(REFERENCE_SCENARIOS)}")
    if policy not in POLICIES:
        raise ValueError(f"unknown reference policy {policy!r}; choose from {', '.join(POLICIES)}")
    seed_base = TEST_SEED_BASE if seed_base is None else seed_base
    env = make_env(scenario, **env_kwargs)
    act = POLICIES[policy](env.observation_layout())
    rng = np.random.default_rng(seed_base)
    task_returns, successes = [], []
    for j in range(episodes):
        obs, _ = env.reset(seed=seed_base + j)
        total = np.zeros(env.num_tasks)
        while True:
            actions = {a: act(i, obs[a], rng) for i, a in enumerate(env.possible_agents)}
            obs, _, terminated, truncated, infos = env.step(actions)
            total += np.sum([infos[a][REWARD_VECTOR_KEY] for a in env.possible_agents], axis=0)
            if all(terminated.values()) or all(truncated.values()):
                break
        task_returns.append(total)
        successes.append(all(bool(infos[a].get("success")) for a in env.possible_agents))
    task = np.array(task_returns)
    return {"scenario": scenario, "policy": policy, "episodes": episodes, "seed_base": seed_base,
            "mean_return": float(task.sum(1).mean()), "std_return": float(task.sum(1).std()),
            "task_returns": task.mean(0).tolist(), "success_rate": float(np.mean(successes))}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reference", help="score a hand-written reference policy (random, assign-and-steer) on B or C",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="navigation", choices=REFERENCE_SCENARIOS)
    p.add_argument("--policy", default="steer", choices=sorted(POLICIES))
    p.add_argument("--episodes", type=int, default=1000, help="episodes, on the test seeds of `tdec eval`")
    p.set_defaults(func=cmd_reference)


def cmd_reference(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise SystemExit("tdec reference: --episodes must be positive")
    result = evaluate_reference(args.scenario, args.policy, args.episodes)
    print(f"{args.policy} on {args.scenario}, {args.episodes} episodes: mean return {result['mean_return']:.2f} "
          f"(std {result['std_return']:.2f}), success {100 * result['success_rate']:.1f} %")
    print(json.dumps(result))
    return 0
