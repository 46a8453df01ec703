"""mpe2's simple_spread as a user's task-decomposed env (`tdec train --env mpe_spread_tdec:make`).

One task per landmark: landmark k's share of the team reward is minus its nearest agent's distance,
and each agent's own collision term is split evenly over the tasks, so the vector sums to mpe2's
reward exactly. The actions are mpe2's Box(0, 1), and the task names are declared on the env
(``task_names``), not in the step's infos.
"""

from __future__ import annotations

import numpy as np
from mpe2 import simple_spread_v3
from pettingzoo import ParallelEnv

from tdec_sim.core.scenarios.base import REWARD_VECTOR_KEY


class SpreadTDec(ParallelEnv):
    metadata = {"name": "mpe_spread_tdec"}  # noqa: RUF012 -- PettingZoo's convention

    def __init__(self, num_agents: int = 3, max_cycles: int = 25) -> None:
        self.env = simple_spread_v3.parallel_env(N=num_agents, continuous_actions=True, max_cycles=max_cycles)
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self.task_names = tuple(f"landmark{k + 1}" for k in range(num_agents))
        self.max_steps = max_cycles

    def observation_space(self, agent: str):
        return self.env.observation_space(agent)

    def action_space(self, agent: str):
        return self.env.action_space(agent)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return obs, infos

    def _landmark_terms(self) -> np.ndarray:
        world = self.env.unwrapped.world
        agents = np.array([a.state.p_pos for a in world.agents])
        landmarks = np.array([lm.state.p_pos for lm in world.landmarks])
        return -np.linalg.norm(landmarks[:, None, :] - agents[None, :, :], axis=-1).min(axis=1)

    def step(self, actions: dict):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        shares = (1.0 - self.env.unwrapped.local_ratio) * self._landmark_terms()
        for agent, reward in rewards.items():
            infos[agent] = {**infos.get(agent, {}),
                            REWARD_VECTOR_KEY: shares + (reward - shares.sum()) / len(shares)}
        self.agents = list(self.env.agents)
        return obs, rewards, terms, truncs, infos


def make(num_agents: int = 3) -> SpreadTDec:
    return SpreadTDec(num_agents=num_agents)
