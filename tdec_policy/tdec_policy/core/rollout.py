"""Running a learner in any PettingZoo ParallelEnv: env construction, episodes, returns.

Reward convention for every reported return: the per-task return of an episode is
sum over agents and steps of r_k^i (the paper's "team performance" on a subtask); the
holistic return is the sum of those over tasks, i.e. sum over agents and steps of R^i.
An env without reward vectors reports one task, "holistic".

Episode success is the env's ``infos[agent]["success"]`` of the last step for every agent
(``None`` when the env reports no success flag).
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tdec_policy.core.algos.base import Learner
from tdec_policy.core.config import json_object
from tdec_policy.core.errors import UserError
from tdec_policy.core.seeds import EVAL_SEED_BASE
from tdec_policy.core.spec import REWARD_VECTOR_KEY, ActionAdapter, EnvSpec, task_kind
from tdec_sim.core.scenarios.base import SUCCESS_KEY


class EnvImportError(UserError, ImportError):
    """A user environment ("module:callable") whose module cannot be imported or lacks the callable."""


def import_env(module_name: str, attr: str) -> Callable[..., Any]:
    """The callable ``attr`` of ``module_name``, or an :class:`EnvImportError` saying what to do."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or module_name
        needed = "" if missing == module_name else f" (imported by the environment module {module_name!r})"
        raise EnvImportError(f"cannot import the environment module {missing!r}{needed}: put the folder that "
                             f"holds it on PYTHONPATH (e.g. PYTHONPATH=/path/to/dir tdec ...)") from None
    if not hasattr(module, attr):
        raise EnvImportError(f"the environment module {module_name!r} ({module.__file__}) has no {attr!r}")
    return getattr(module, attr)


def env_factory(
    scenario: str, env: str = "", num_agents: int = 0, max_steps: int = 0, env_kwargs: str = ""
) -> Callable[[], Any]:
    """A zero-argument constructor of the run's env.

    ``env`` = "module:callable" builds a user ParallelEnv (called with ``num_agents=`` when
    that is set); otherwise ``scenario`` is a tdec scenario name, given ``num_agents`` and
    ``max_steps`` (0 keeps the scenario's default; the scenario validates them). ``env_kwargs``
    (a JSON object) adds further constructor arguments in both cases.
    """
    extra = json_object("env_kwargs", env_kwargs)
    if env:
        module_name, _, attr = env.partition(":")
        if not module_name or not attr:
            raise ValueError(f"--env must look like 'package.module:callable', got {env!r}")
        factory = import_env(module_name, attr)
        user_kwargs = {"num_agents": num_agents, **extra} if num_agents > 0 else extra
        return lambda: factory(**user_kwargs)

    from tdec_sim.core.scenarios import make_env

    kwargs: dict[str, Any] = {"num_agents": num_agents or None, "max_steps": max_steps or None, **extra}
    return lambda: make_env(scenario, **kwargs)


def merge_env_kwargs(base: str, extra: str) -> str:
    """``extra``'s constructor arguments over ``base``'s, each a JSON object ("" for none)."""
    if not extra:
        return base
    return json.dumps({**json_object("env_kwargs", base), **json_object("train_env_kwargs", extra)})


@dataclass
class EpisodeResult:
    """Returns of one episode under the module's reward convention."""

    task_returns: np.ndarray  # [M_env], summed over agents and steps
    steps: int
    success: bool | None

    @property
    def holistic_return(self) -> float:
        return float(self.task_returns.sum())


class EnvRunner:
    """Steps one env with one learner; stacks per-agent dicts into [N, ...] arrays and back."""

    def __init__(self, env: Any, spec: EnvSpec, learner: Learner, max_steps: int) -> None:
        self.env = env
        self.spec = spec
        self.learner = learner
        self.max_steps = max_steps if max_steps > 0 else (spec.max_steps or 10**9)
        self.adapter = ActionAdapter(spec, discrete_learner=learner.discrete)
        self.agents = spec.agents
        self.task_names = spec.task_names

    def runner_for(self, seed: int) -> EnvRunner:
        """The runner that plays the episode of ``seed`` (this one; a :class:`MixedRunner` picks a member)."""
        return self

    def _observe(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.learner.uses_state_index:
            return np.array([[self.env.state_index(a)] for a in self.agents], np.float32)
        return np.stack([np.asarray(obs[a], np.float32) for a in self.agents])

    def _rewards(self, rewards: dict[str, float], infos: dict[str, dict]) -> np.ndarray:
        if not self.spec.reward_vector:
            return np.array([[float(rewards[a])] for a in self.agents])
        return np.stack([np.asarray(infos[a][REWARD_VECTOR_KEY], np.float64) for a in self.agents])

    def run_episode(self, seed: int, explore: bool, train: bool,
                    on_step: Callable[[int, dict[str, dict]], None] | None = None) -> EpisodeResult:
        """One episode from ``reset(seed=seed)``; with ``train`` every transition is learned from.

        ``on_step(t, infos)`` (e.g. a renderer) is called after the reset (t = 0, no infos) and after
        every step t with that step's infos.
        """
        learner = self.learner
        bind = getattr(learner, "bind_team", None)
        if bind is not None:  # a learner for teams of any size acts in this runner's team from now on
            bind(self.spec)
        obs_dict, _ = self.env.reset(seed=seed)
        if on_step is not None:
            on_step(0, {})
        obs = self._observe(obs_dict)
        returns = np.zeros(self.spec.num_tasks)
        infos: dict[str, dict] = {}
        steps = 0
        for t in range(self.max_steps):
            act = learner.act(obs, explore)
            if train:
                learner.stager.complete(act)
            next_obs_dict, rewards, terms, truncs, infos = self.env.step(self.adapter.to_env(act))
            reward = self._rewards(rewards, infos)
            returns += reward.sum(0)
            if on_step is not None:
                on_step(t + 1, infos)
            next_obs = self._observe(next_obs_dict)
            terminated = np.array([bool(terms[a]) for a in self.agents], np.float32)
            done = bool(terminated.any() or any(truncs.values()) or not self.env.agents or t == self.max_steps - 1)
            steps = t + 1
            if train:
                # A cut episode (time limit, or some agents still running) has no a_{t+1}.
                boot = None
                if done and not terminated.all():
                    boot, terminated = learner.cut_transition(next_obs, terminated)
                learner.stager.stage(obs, act, reward, next_obs, terminated, bootstrap_act=boot)
                learner.train_step()
            obs = next_obs
            if done:
                break
        flags = [infos.get(a, {}).get(SUCCESS_KEY) for a in self.agents]
        success = None if any(f is None for f in flags) else all(bool(f) for f in flags)
        return EpisodeResult(returns, steps, success)


class MixedRunner:
    """Episodes in a mix of teams (``TrainConfig.env_mix``): the episode of seed s runs in member s % K.

    Teams of different sizes have different sub-tasks (B's one per target), so an episode's per-task
    returns are summed by kind of sub-task ("target1", "target2", ... -> "target"), in the order the kinds
    first appear; the holistic return and success are the member's.
    """

    def __init__(self, runners: list[EnvRunner]) -> None:
        if not runners:
            raise ValueError("a mix of teams needs at least one member")
        self.runners = runners
        kinds: list[str] = []
        for r in runners:
            for k in map(task_kind, r.spec.task_names):
                if k not in kinds:
                    kinds.append(k)
        self.task_names = tuple(kinds)
        self._index = [np.array([kinds.index(task_kind(n)) for n in r.spec.task_names]) for r in runners]

    @property
    def learner(self) -> Learner:
        return self.runners[0].learner

    @property
    def env(self) -> Any:
        """The first member's env (a renderer asks :meth:`runner_for` for the env of its episode)."""
        return self.runners[0].env

    @property
    def spec(self) -> EnvSpec:
        return self.runners[0].spec

    @property
    def max_steps(self) -> int:
        return max(r.max_steps for r in self.runners)

    def runner_for(self, seed: int) -> EnvRunner:
        return self.runners[seed % len(self.runners)]

    def run_episode(self, seed: int, explore: bool, train: bool,
                    on_step: Callable[[int, dict[str, dict]], None] | None = None) -> EpisodeResult:
        member = seed % len(self.runners)
        result = self.runners[member].run_episode(seed, explore, train, on_step)
        kinds = np.zeros(len(self.task_names))
        np.add.at(kinds, self._index[member], result.task_returns)
        return EpisodeResult(kinds, result.steps, result.success)


def evaluate(runner: EnvRunner | MixedRunner, episodes: int, seed_base: int = EVAL_SEED_BASE,
             per_episode: bool = False) -> dict[str, Any]:
    """Deterministic episodes on fixed seeds ``seed_base + j``; means under the reward convention.
    ``per_episode`` adds each episode's holistic return and success (a published test's trial record,
    which a later check replays a sample of)."""
    results = [runner.run_episode(seed_base + j, explore=False, train=False) for j in range(episodes)]
    task = np.stack([r.task_returns for r in results])
    holistic = task.sum(1)
    flags = [r.success for r in results]
    out = {
        "episodes": episodes,
        "mean_return": float(holistic.mean()),
        "std_return": float(holistic.std()),
        "task_returns": task.mean(0).tolist(),
        "success_rate": None if any(f is None for f in flags) else float(np.mean(flags)),
        "mean_steps": float(np.mean([r.steps for r in results])),
    }
    if per_episode:
        out |= {"episode_returns": holistic.tolist(), "episode_successes": flags}
    return out


def episode_outcome(runner: EnvRunner | MixedRunner, seed: int) -> tuple[float, bool | None]:
    """One deterministic episode's holistic return and success, summed as :func:`evaluate` sums them."""
    result = runner.run_episode(seed, explore=False, train=False)
    return float(np.asarray(result.task_returns).sum()), result.success


def episode_seed(run_seed: int, episode: int) -> int:
    """Env seed of training episode ``episode`` of a run: fixed per (run seed, episode) for resume."""
    return int(np.random.SeedSequence([run_seed, episode]).generate_state(1)[0])
