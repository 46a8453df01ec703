"""tdec's worlds as a BenchMARL task (issue 23), for scripts/benchmarl_side_by_side.py.

Needs the BenchMARL virtualenv (scripts/benchmarl_venv.sh). ``TdecTask(name="TDEC_B", config={"world": "B"})``
is a :class:`benchmarl.environments.common.TaskClass` whose envs are tdec's B (``navigation``), C
(``dynamic_targets``) or VMAS's ``navigation`` (scripts/vmas_navigation.py) behind torchrl's
PettingZooWrapper, every robot in one group ("agents"; BenchMARL then shares the parameters within it, as
tdec's mappo_tdec does). Its classes live at module level because BenchMARL pickles the task.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from benchmarl.environments.common import TaskClass
from benchmarl.experiment.callback import Callback
from pettingzoo import ParallelEnv
from tensordict import TensorDict
from torchrl.data import Composite
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import ExplorationType, MarlGroupMapType, set_exploration_type

TDEC_SCENARIOS = {"B": "navigation", "C": "dynamic_targets", "O": "obstacles"}  # O: 4 robots, random maps


def make_world(world: str) -> Any:
    """A fresh ParallelEnv of ``world`` ("B", "C" or "vmas") with tdec's infos (reward_vector, success)."""
    if world == "vmas":
        from vmas_navigation import make_env as make_vmas

        return make_vmas()
    from tdec_sim.core.scenarios import make_env

    return make_env(TDEC_SCENARIOS[world])


class BareInfos(ParallelEnv):
    """``world`` without its infos: torchrl's PettingZooWrapper builds specs from the infos and cannot hold
    task names or per-target vectors; BenchMARL learns from the summed reward alone."""

    def __init__(self, world: str) -> None:
        self.env = make_world(world)
        self.possible_agents = list(self.env.possible_agents)
        self.agents = list(self.possible_agents)
        self.metadata = {"name": f"tdec_{world}", "render_modes": []}
        self.max_steps = self.env.max_steps

    def observation_space(self, agent: str) -> Any:
        return self.env.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self.env.action_space(agent)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        obs, _ = self.env.reset(seed=seed)
        self.agents = list(self.env.agents)
        return obs, {a: {} for a in self.possible_agents}

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        obs, rew, term, trunc, _ = self.env.step(actions)
        self.agents = list(self.env.agents)
        return obs, rew, term, trunc, {a: {} for a in self.possible_agents}

    def render(self) -> None:
        return None

    def close(self) -> None:
        self.env.close()


class TdecTask(TaskClass):
    """BenchMARL's TaskClass of a tdec world (``config = {"world": "B" | "C" | "vmas"}``); continuous actions."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], Any]:
        world = self.config["world"]
        return lambda: PettingZooWrapper(BareInfos(world), return_state=False,
                                         group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
                                         categorical_actions=False, seed=seed, device=device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: Any) -> bool:
        return False

    def max_steps(self, env: Any) -> int:
        return int(make_world(self.config["world"]).max_steps)

    def group_map(self, env: Any) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: Any) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != "observation":
                    del spec[group][key]
        return spec

    def info_spec(self, env: Any) -> None:
        return None

    def state_spec(self, env: Any) -> None:
        return None

    def action_mask_spec(self, env: Any) -> None:
        return None

    def action_spec(self, env: Any) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "tdec"


def benchmarl_actor(experiment: Any) -> Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """The experiment's current policy as a deterministic map from a tdec observation dict to actions."""
    (group, agents), = experiment.group_map.items()

    def act(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        x = torch.as_tensor(np.stack([obs[a] for a in agents]), dtype=torch.float32)
        td = TensorDict({group: TensorDict({"observation": x}, batch_size=[len(agents)])}, batch_size=[])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = experiment.policy(td)
        a = out[group, "action"].numpy()
        return {agent: a[i] for i, agent in enumerate(agents)}

    return act


class TestCallback(Callback):
    """After each training iteration: ``curve.record`` (scripts/benchmarl_side_by_side.Curve) the experiment's
    policy when its frames pass a test point or reach ``steps``."""

    def __init__(self, curve: Any, steps: int) -> None:
        super().__init__()
        self.curve, self.steps = curve, steps

    def on_train_end(self, training_td: Any, group: str) -> None:
        frames = self.experiment.total_frames
        if self.curve.due(frames) or frames >= self.steps:
            self.curve.record(frames, benchmarl_actor(self.experiment))


def check_wrapper(world: str, episodes: int, seed_base: int) -> list[tuple[int, float, float, float]]:
    """The assign-and-steer controller (tdec_policy.core.reference) through :class:`TdecTask`'s env and on the
    raw world, the same seeds: each episode's (seed, return through the wrapper, raw return, largest
    observation difference). Equal returns say that BenchMARL sees the observations, applies the actions and
    collects the rewards of tdec's world."""
    from tdec_policy.core.reference import steer_policy

    env = TdecTask(name=f"TDEC_{world}", config={"world": world}).get_env_fun(1, True, None, "cpu")()
    raw = make_world(world)
    act = steer_policy(raw.observation_layout())
    (group, agents), = env.group_map.items()
    rows = []
    for j in range(episodes):
        td, (obs, _) = env.reset(seed=seed_base + j), raw.reset(seed=seed_base + j)
        wrapped = direct = diff = 0.0
        for _ in range(raw.max_steps):
            diff = max(diff, float(np.abs(td[group, "observation"].numpy() - np.stack([obs[a] for a in agents])).max()))
            actions = {a: act(i, obs[a], None) for i, a in enumerate(agents)}
            td[group, "action"] = torch.as_tensor(np.stack([actions[a] for a in agents]), dtype=torch.float32)
            td = env.step(td)
            wrapped += float(td["next", group, "reward"].sum())
            obs, _, terms, truncs, infos = raw.step(actions)
            direct += sum(float(np.sum(infos[a]["reward_vector"])) for a in agents)
            done = bool(td["next", "done"].any())
            td = td["next"]
            if done or any(terms.values()) or any(truncs.values()):
                break
        rows.append((seed_base + j, wrapped, direct, diff))
    return rows
