"""What a learner needs to know about an environment, read off any PettingZoo ParallelEnv.

The learners never touch PettingZoo themselves: they are built from an :class:`EnvSpec` (agent
count, observation size, action kind, number of tasks M) and exchange plain stacked numpy
arrays [N, ...]. This keeps them usable from the ROS trainer node, where transitions arrive
as messages, and from :mod:`tdec_policy.core.train`, where they come from ``env.step``.

An environment whose infos carry no ``reward_vector`` is a single task (M = 1) whose reward is
the holistic one, so users' own envs train through exactly the same code path.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import asdict, dataclass

import numpy as np
from gymnasium import spaces

from tdec_sim.core.scenarios.base import REWARD_VECTOR_KEY, TASK_NAMES_KEY


@dataclass(frozen=True)
class EnvSpec:
    """Shapes and kinds of a multi-agent environment, as primitives so it can go in a checkpoint."""

    agents: tuple[str, ...]
    obs_dim: int
    num_tasks: int
    task_names: tuple[str, ...]
    continuous: bool
    act_dim: int  # continuous: size of the action vector; discrete: 1
    num_actions: int  # discrete: |A| of each agent; continuous: 0
    act_low: tuple[float, ...] = ()
    act_high: tuple[float, ...] = ()
    max_steps: int | None = None
    reward_vector: bool = True  # False: the env gave no vector and M = 1 is the holistic reward
    tabular: bool = False  # the env offers state_index(agent) for exact tabular methods
    # The env's observation_layout(): (field, size) pairs in order; () when it offers none.
    obs_layout: tuple[tuple[str, int], ...] = ()

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> EnvSpec:
        d = dict(d)
        for key in ("agents", "task_names", "act_low", "act_high"):
            d[key] = tuple(d[key])
        d["obs_layout"] = tuple((str(name), int(size)) for name, size in d.get("obs_layout", ()))
        return cls(**d)


def task_kind(name: str) -> str:
    """A sub-task's kind: its name without the trailing index ("target3" -> "target"), so that teams with
    different numbers of targets have the same kinds of sub-task."""
    return re.sub(r"\d+$", "", name) or name


def spec_from_env(env, seed: int = 0) -> EnvSpec:
    """Probe a ParallelEnv with one reset and one random step and describe it.

    The probe consumes env randomness; callers reset with their own seed afterwards.
    """
    agents = tuple(env.possible_agents)
    obs_spaces = [env.observation_space(a) for a in agents]
    act_spaces = [env.action_space(a) for a in agents]
    obs_shapes = {tuple(s.shape) for s in obs_spaces}
    if len(obs_shapes) != 1 or len(next(iter(obs_shapes))) != 1:
        raise ValueError(f"all agents need flat observations of one size, got shapes {sorted(obs_shapes)}")
    obs_dim = int(next(iter(obs_shapes))[0])

    first = act_spaces[0]
    if isinstance(first, spaces.Box):
        if any(not isinstance(s, spaces.Box) or s.shape != first.shape for s in act_spaces):
            raise ValueError("all agents need the same Box action space")
        if len(first.shape) != 1:
            raise ValueError(f"Box actions must be flat vectors, got shape {first.shape}")
        continuous, act_dim, num_actions = True, int(first.shape[0]), 0
        low, high = tuple(float(x) for x in first.low), tuple(float(x) for x in first.high)
    elif isinstance(first, spaces.Discrete):
        if any(not isinstance(s, spaces.Discrete) or s.n != first.n for s in act_spaces):
            raise ValueError("all agents need the same Discrete action space")
        continuous, act_dim, num_actions, low, high = False, 1, int(first.n), (), ()
    else:
        raise ValueError(f"unsupported action space {first!r} (Box or Discrete only)")

    env.reset(seed=seed)
    for i, space in enumerate(act_spaces):
        space.seed(seed + i)
    _, rewards, _, _, infos = env.step({a: s.sample() for a, s in zip(agents, act_spaces, strict=True)})
    info = infos.get(agents[0], {})
    vec = info.get(REWARD_VECTOR_KEY)
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    if vec is None:
        num_tasks, names, has_vector = 1, ("holistic",), False
    else:
        num_tasks = len(vec)
        # The step's infos name the tasks, else the env's own task_names (as every tdec world declares them).
        declared = info.get(TASK_NAMES_KEY) or getattr(base, "task_names", None) or getattr(env, "task_names", None)
        names = tuple(str(n) for n in declared) if declared else tuple(f"task{k + 1}" for k in range(num_tasks))
        if len(names) != num_tasks:
            raise ValueError(f"the env names {len(names)} tasks ({', '.join(names)}) for a reward vector of "
                             f"{num_tasks}")
        has_vector = True
        total = float(np.sum(vec))
        if not np.isclose(total, float(rewards[agents[0]]), rtol=1e-6, atol=1e-6):
            raise ValueError(f"reward {rewards[agents[0]]} of {agents[0]} is not the sum of its vector {vec}")

    max_steps = getattr(base, "max_steps", None)
    layout = getattr(base, "observation_layout", None)
    obs_layout = tuple((str(name), int(size)) for name, size in layout()) if callable(layout) else ()
    if obs_layout and sum(size for _, size in obs_layout) != obs_dim:
        covered = sum(size for _, size in obs_layout)
        raise ValueError(f"observation_layout() covers {covered} values, the observation has {obs_dim}")
    return EnvSpec(
        agents=agents,
        obs_dim=obs_dim,
        num_tasks=num_tasks,
        task_names=names,
        continuous=continuous,
        act_dim=act_dim,
        num_actions=num_actions,
        act_low=low,
        act_high=high,
        max_steps=int(max_steps) if max_steps is not None else None,
        reward_vector=has_vector,
        tabular=callable(getattr(env, "state_index", None)),
        obs_layout=obs_layout,
    )


class ActionAdapter:
    """Maps a learner's action (index or vector) to what the env expects.

    Value-based learners on a continuous world use the paper's discretisation: each action
    dimension takes {low, centre, high} — for Box(-1, 1, (2,)) the 9 actions {-1, 0, 1}^2.
    Actor-critic learners output [-1, 1] (tanh), mapped affinely onto the Box bounds. An on-policy
    learner's Gaussian sample can fall outside [-1, 1]: the env gets it clipped to the Box (what
    tdec's worlds do themselves, and what a PettingZoo env such as mpe2's asks for, warning on every
    step otherwise), while the learner keeps the sample it drew, whose probability PPO learns from.
    """

    def __init__(self, spec: EnvSpec, discrete_learner: bool) -> None:
        self.spec = spec
        self.table: np.ndarray | None = None
        if discrete_learner and spec.continuous:
            levels = [
                (lo, 0.5 * (lo + hi), hi) for lo, hi in zip(spec.act_low, spec.act_high, strict=True)
            ]
            self.table = np.array(list(itertools.product(*levels)), np.float32)
        elif not discrete_learner and not spec.continuous:
            raise ValueError("continuous-action algorithms (madpg, madpg_tdec) need a Box action space")
        low, high = np.asarray(spec.act_low, np.float32), np.asarray(spec.act_high, np.float32)
        self._scale, self._mid = (high - low) / 2.0, (high + low) / 2.0
        self._low, self._high = low, high

    @property
    def num_actions(self) -> int:
        """Size of the discrete action set the learner chooses from."""
        return len(self.table) if self.table is not None else self.spec.num_actions

    def to_env(self, actions: np.ndarray) -> dict[str, np.ndarray | int]:
        """Per-agent env actions from the learner's stacked [N] indices or [N, A] vectors."""
        if self.table is not None:
            vecs = self.table[actions]
            return {a: vecs[i] for i, a in enumerate(self.spec.agents)}
        if self.spec.continuous:
            scaled = np.clip(actions * self._scale + self._mid, self._low, self._high)
            return {a: scaled[i] for i, a in enumerate(self.spec.agents)}
        return {a: int(actions[i]) for i, a in enumerate(self.spec.agents)}


def spec_mismatch(model: EnvSpec, world: EnvSpec) -> str:
    """In one line, how the world a model was trained on differs from the world it is asked to drive."""
    def team(spec: EnvSpec) -> str:
        return f"{spec.num_agents} robot{'s' * (spec.num_agents != 1)} with {spec.obs_dim} observations each"

    if (model.num_agents, model.obs_dim) != (world.num_agents, world.obs_dim):
        return f"this model drives {team(model)}; the world has {team(world)}"
    if model.task_names != world.task_names:
        return (f"this model learned the tasks {', '.join(model.task_names)}; the world has "
                f"{', '.join(world.task_names)}")
    if (model.continuous, model.act_dim, model.num_actions) != (world.continuous, world.act_dim, world.num_actions):
        return "this model's actions are not the world's (another action space)"
    if model.obs_layout != world.obs_layout:
        return (f"this model reads the observation as {' | '.join(f'{n} {k}' for n, k in model.obs_layout)}; the world "
                f"sends {' | '.join(f'{n} {k}' for n, k in world.obs_layout)}")
    return "the world changed since the checkpoint (its episode length, bounds or tabular form)"
