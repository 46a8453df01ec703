"""Hand-written reference policies, so that a learned return has a floor and a yardstick.

* ``random``: uniform actions in [-1, 1]^2, the floor.
* ``still``: zero actions; the robots stay where they start (the other floor: on B it scores above random).
* ``steer``: assign and steer. On B and C each robot reads its own observation only (decentralised,
  the same inputs as a learned actor): it rebuilds every robot's and target's position relative to
  itself, solves the robot-to-target assignment of least total distance (Hungarian method), and steers
  to its target with a PD force ``kp (T - A) + kd (v_T - v)`` (``v_T`` is 0 on B; C observes the
  targets' velocities). Every robot solves the same assignment problem (up to float32 rounding of its
  observation), so they agree on it; the tests check that along whole episodes. Among walls (``obstacles``,
  whose observation holds only the nearest targets and peers) the same law runs on the world's state,
  blind to the walls (``planner.WallBlindSteer``), so that what walls cost it is measured.
* ``plan`` (``obstacles`` only): Hungarian assignment on path lengths, paths down the free-space
  distance fields, ORCA between robots (``planner.Planner``), on the world's state as a robot with the
  map and localisation has it.

``tdec reference --scenario S --policy P`` scores one on the test seeds of ``tdec eval``, so its
numbers sit beside the best models' tests in ``results/``.
"""

from __future__ import annotations

import argparse
import json
import shlex
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tdec_policy.core.errors import UserError
from tdec_policy.core.spec import REWARD_VECTOR_KEY
from tdec_policy.core.steering import STEER_KD, STEER_KP, assignment, observation_fields, steer_to
from tdec_sim.core.scenarios import make_env

Policy = Callable[[int, np.ndarray, np.random.Generator], np.ndarray]
REFERENCE_SCENARIOS = ("navigation", "dynamic_targets", "obstacles")
REFERENCE_POLICIES = ("plan", "random", "steer", "still")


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


def still_policy(layout: list[tuple[str, int]]) -> Policy:
    def act(robot: int, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(2)
    return act


POLICIES: dict[str, Callable[[list[tuple[str, int]]], Policy]] = {"random": random_policy, "steer": steer_policy,
                                                                  "still": still_policy}


class Controller(Protocol):
    """A team's actions, one step at a time; ``reset`` after every ``env.reset``."""

    def reset(self) -> None: ...

    def actions(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]: ...


class ObservationController:
    """Each robot acts on its own observation with a per-robot policy (B's and C's references)."""

    def __init__(self, env: Any, policy: Policy) -> None:
        self.agents, self.policy = list(env.possible_agents), policy

    def reset(self) -> None:
        """Per-robot policies keep no state between steps."""

    def actions(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
        return {a: self.policy(i, obs[a], rng) for i, a in enumerate(self.agents)}


class TeamController:
    """A controller of the whole team on the world's state (``planner.Planner``, ``planner.WallBlindSteer``)."""

    def __init__(self, env: Any, team: Any) -> None:
        self.agents, self.team = list(env.possible_agents), team

    def reset(self) -> None:
        self.team.reset()

    def actions(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
        return dict(zip(self.agents, self.team.actions(), strict=True))


def make_controller(scenario: str, policy: str, env: Any) -> Controller:
    """Reference policy ``policy`` for ``env`` (an instance of ``scenario``); ValueError if it has none."""
    if scenario not in REFERENCE_SCENARIOS:
        raise ValueError(f"reference policies need robots and targets: {', '.join(REFERENCE_SCENARIOS)}")
    if policy not in REFERENCE_POLICIES:
        raise ValueError(f"unknown reference policy {policy!r}; choose from {', '.join(REFERENCE_POLICIES)}")
    if policy in ("random", "still") or scenario != "obstacles":
        if policy == "plan":
            raise ValueError("the plan policy needs walls to plan round: use it with --scenario obstacles")
        return ObservationController(env, POLICIES[policy](env.observation_layout()))
    from tdec_policy.core.planner import Planner, WallBlindSteer

    return TeamController(env, Planner(env) if policy == "plan" else WallBlindSteer(env))


def evaluate_reference(scenario: str, policy: str, episodes: int, seed_base: int | None = None,
                       per_episode: bool = False, **env_kwargs: Any) -> dict[str, Any]:
    """Mean return (summed over robots and tasks, as ``tdec eval``), per-task returns and success rate
    of a reference policy over ``episodes`` episodes on seeds ``seed_base + j`` (default: the test seeds);
    ``per_episode`` adds each episode's seed, return and success (``trials``), a record that the first
    episodes of a shorter run replay exactly (the random policy's stream runs on from episode to episode)."""
    from tdec_policy.core.seeds import TEST_SEED_BASE

    if scenario not in REFERENCE_SCENARIOS:
        raise ValueError(f"reference policies need robots and targets: {', '.join(REFERENCE_SCENARIOS)}")
    seed_base = TEST_SEED_BASE if seed_base is None else seed_base
    env = make_env(scenario, **env_kwargs)
    controller = make_controller(scenario, policy, env)
    rng = np.random.default_rng(seed_base)
    task_returns, successes, contacts = [], [], []
    for j in range(episodes):
        obs, _ = env.reset(seed=seed_base + j)
        controller.reset()
        total = np.zeros(env.num_tasks)
        touched = 0
        while True:
            obs, _, terminated, truncated, infos = env.step(controller.actions(obs, rng))
            total += np.sum([infos[a][REWARD_VECTOR_KEY] for a in env.possible_agents], axis=0)
            touched += sum(infos[a].get("collisions", 0) for a in env.possible_agents)
            if all(terminated.values()) or all(truncated.values()):
                break
        task_returns.append(total)
        successes.append(all(bool(infos[a].get("success")) for a in env.possible_agents))
        contacts.append(touched)
    task = np.array(task_returns)
    return {"scenario": scenario, "policy": policy, "episodes": episodes, "seed_base": seed_base,
            "mean_return": float(task.sum(1).mean()), "std_return": float(task.sum(1).std()),
            "task_returns": task.mean(0).tolist(), "success_rate": float(np.mean(successes)),
            "contacts_per_episode": float(np.mean(contacts)),
            **({"trials": [{"seed": seed_base + j, "return": float(r), "success": bool(s)}
                           for j, (r, s) in enumerate(zip(task.sum(1), successes, strict=True))]}
               if per_episode else {})}


def render_reference(scenario: str, policy: str, out: str | Path, seed: int | None = None, fps: int = 8,
                     every: int = 1, dpi: int = 100, **env_kwargs: Any) -> Path:
    """Draw one episode of a reference policy into a GIF (``tdec reference --render``), planned paths included."""
    from tdec_policy.core.render import render_trace, trace_controller
    from tdec_policy.core.seeds import TEST_SEED_BASE

    seed = TEST_SEED_BASE if seed is None else seed
    env = make_env(scenario, **env_kwargs)
    controller = make_controller(scenario, policy, env)
    rng = np.random.default_rng(seed)
    team = getattr(controller, "team", None)
    trace = trace_controller(env, lambda obs: controller.actions(obs, rng), seed, getattr(team, "paths", None),
                             controller.reset)
    total = float(np.sum(trace.task_rewards))
    where = Path(env_kwargs["map"]).stem if env_kwargs.get("map") else "a random map"
    return render_trace(trace, out, title=f"{policy} on {scenario} ({where}), seed {seed}: return {total:.1f}",
                        fps=fps, every=every, dpi=dpi)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reference", help="score a hand-written reference policy (random, still, steer, plan) on B, "
                       "C or O",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="navigation", choices=REFERENCE_SCENARIOS)
    p.add_argument("--policy", default="steer", choices=REFERENCE_POLICIES)
    p.add_argument("--episodes", type=int, default=1000, help="episodes, on the test seeds of `tdec eval`")
    p.add_argument("--num-agents", type=int, default=0, help="robots, and as many targets (0: the scenario's)")
    p.add_argument("--env-kwargs", default="", help='JSON object of scenario arguments, e.g. '
                   '\'{"map": "tdec_sim/maps/warehouse.yaml"}\'')
    p.add_argument("--out", default="", help="also write the result, with this command, to this JSON file")
    p.add_argument("--trials", action="store_true", help="--out also records each episode's seed, return and "
                   "success (what tests replay a sample of)")
    p.add_argument("--render", default="", metavar="GIF", help="instead of scoring, draw one episode into this GIF")
    p.add_argument("--seed", type=int, default=None, help="--render's episode seed (default: the first test seed)")
    p.add_argument("--every", type=int, default=1, metavar="K", help="--render draws every K-th step (a smaller GIF)")
    p.add_argument("--dpi", type=int, default=100, help="--render's dots per inch (a smaller GIF)")
    p.set_defaults(func=cmd_reference)


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario arguments of ``--env-kwargs`` and ``--num-agents``; UserError if malformed."""
    try:
        kwargs = json.loads(args.env_kwargs) if args.env_kwargs else {}
    except json.JSONDecodeError as exc:
        raise UserError(f"--env-kwargs must be a JSON object: {exc}") from None
    if not isinstance(kwargs, dict):
        raise UserError(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if args.num_agents < 0:
        raise UserError(f"--num-agents must be positive (0: the scenario's default), got {args.num_agents}")
    if args.num_agents:
        kwargs["num_agents"] = args.num_agents
    return kwargs


def cmd_reference(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise UserError("--episodes must be positive")
    kwargs = _env_kwargs(args)
    try:
        if args.render:
            print(render_reference(args.scenario, args.policy, args.render, args.seed, every=args.every, dpi=args.dpi,
                                   **kwargs))
            return 0
        result = evaluate_reference(args.scenario, args.policy, args.episodes, per_episode=args.trials, **kwargs)
    except ValueError as exc:  # the scenario's or the policy's refusal of a setting (a MapError among them)
        raise UserError(str(exc)) from None
    print(f"{args.policy} on {args.scenario}, {args.episodes} episodes: mean return {result['mean_return']:.2f} "
          f"(std {result['std_return']:.2f}), success {100 * result['success_rate']:.1f} %")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        command = ["tdec", "reference", "--scenario", args.scenario, "--policy", args.policy, "--episodes",
                   str(args.episodes), *(["--num-agents", str(args.num_agents)] if args.num_agents else []),
                   *(["--env-kwargs", args.env_kwargs] if args.env_kwargs else []), "--out", args.out,
                   *(["--trials"] if args.trials else [])]
        record = {**result, "env_kwargs": kwargs, "command": shlex.join(command)}
        partial = out.with_suffix(out.suffix + ".partial")
        # A record of every episode stays compact (1,000 trials); a summary stays readable.
        partial.write_text((json.dumps(record, separators=(",", ":")) if args.trials else json.dumps(record, indent=1))
                           + "\n")
        partial.replace(out)  # a finished evaluation appears whole, or not at all
    print(json.dumps({k: v for k, v in result.items() if k != "trials"}))
    return 0
