"""A tiny holistic-reward ParallelEnv (no reward vector), standing in for a user's own env.

Two agents on a line each push themselves towards the origin; the reward is -|x| per agent.
It gives no ``reward_vector``, so tdec must train it with M = 1.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class LineEnv(ParallelEnv):
    metadata = {"name": "policy_tiny_line"}  # noqa: RUF012 -- PettingZoo's convention

    def __init__(self, num_agents: int = 2, max_steps: int = 15) -> None:
        self.possible_agents = [f"robot{i + 1}" for i in range(num_agents)]
        self.agents: list[str] = []
        self.max_steps = max_steps
        self._rng = np.random.default_rng()

    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def action_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        t = self._t / self.max_steps
        return {a: np.array([self._x[i], t], np.float32) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._x = self._rng.uniform(-2, 2, len(self.possible_agents))
        self._t = 0
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        for i, a in enumerate(self.possible_agents):
            self._x[i] += 0.3 * float(np.clip(actions[a], -1, 1)[0])
        self._t += 1
        rewards = {a: -abs(float(self._x[i])) for i, a in enumerate(self.possible_agents)}
        done = self._t >= self.max_steps
        terms = dict.fromkeys(self.possible_agents, False)
        truncs = dict.fromkeys(self.possible_agents, done)
        obs = self._obs()
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, {a: {} for a in self.possible_agents}


def make(num_agents: int = 2) -> LineEnv:
    return LineEnv(num_agents=num_agents)
