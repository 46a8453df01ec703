"""VMAS's ``navigation`` scenario as a PettingZoo-style ParallelEnv with tdec's reward vectors (issue 23).

    PYTHONPATH=scripts:tdec_policy:tdec_sim /work/bm-venv/bin/python -m tdec_policy.cli train \\
        --algo mappo_tdec --env vmas_navigation:make_env --set ppo_sort_inputs=false ...

(or ``--learners tdec`` of scripts/benchmarl_side_by_side.py with ``--world vmas``). It needs vmas, which
only the BenchMARL virtualenv (scripts/benchmarl_venv.sh) has; tdec_sim and tdec_policy stay free of it,
so the adapter lives here beside the one script that uses it rather than in a package that would have to
declare or guard the import.

The sub-tasks are the agents' goals: VMAS rewards agent i with the decrease of its own distance to its
goal (``pos_rew``, shaping factor 1), plus ``final_reward`` when every agent is on its goal, plus its
collision penalty. With ``shared_rew`` (BenchMARL's task: false) every agent gets the sum of all the goal
rewards. Robot i's sub-reward for goal k is::

    r_k^i = pos_rew_k [k == i unless shared_rew] + (final_rew + collision_rew_i) / N

so ``sum_k r_k^i`` is exactly VMAS's reward of agent i (tdec checks that). ``infos[a]["success"]`` is
VMAS's own ``done``: every agent within its goal's radius; VMAS ends the episode there, or after
``max_steps`` (100, BenchMARL's task).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
import vmas
from gymnasium import spaces


class VmasNavigation:
    """One VMAS ``navigation`` world (num_envs=1, continuous actions) behind the ParallelEnv API."""

    metadata: ClassVar[dict[str, Any]] = {"name": "vmas_navigation", "render_modes": []}

    def __init__(self, num_agents: int = 3, max_steps: int = 100, shared_rew: bool = False,
                 collisions: bool = True, **scenario_kwargs: Any) -> None:
        self.max_steps = max_steps
        self.shared_rew = shared_rew
        self._env = vmas.make_env("navigation", num_envs=1, device="cpu", continuous_actions=True,
                                  max_steps=max_steps, dict_spaces=True, terminated_truncated=True,
                                  n_agents=num_agents, shared_rew=shared_rew, collisions=collisions,
                                  **scenario_kwargs)
        self._scenario = self._env.scenario
        self.possible_agents = [a.name for a in self._env.agents]
        self.agents: list[str] = []
        self.task_names = tuple(f"goal_{a}" for a in self.possible_agents)
        obs_spaces, act_spaces = self._env.observation_space, self._env.action_space
        self._obs_spaces = {a: spaces.Box(-np.inf, np.inf, obs_spaces[a].shape, np.float32)
                            for a in self.possible_agents}
        self._act_spaces = {a: spaces.Box(np.asarray(act_spaces[a].low, np.float32),
                                          np.asarray(act_spaces[a].high, np.float32), dtype=np.float32)
                            for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    def _obs(self, obs: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
        return {a: obs[a][0].numpy().astype(np.float32) for a in self.possible_agents}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._env.seed(seed)
        obs = self._env.reset()
        self.agents = list(self.possible_agents)
        names = {"task_names": self.task_names}
        return self._obs(obs), {a: dict(names) for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        # Clipped to the action box as tdec's worlds clip their forces (VMAS asserts the range instead): an
        # exploring Gaussian policy's samples leave it.
        act = [torch.as_tensor(np.clip(np.asarray(actions[a], np.float32), self._act_spaces[a].low,
                                       self._act_spaces[a].high)).reshape(1, -1) for a in self.possible_agents]
        obs, rews, terminated, truncated, _ = self._env.step(act)
        agents = self._env.agents
        n = len(agents)
        goal = [float(a.pos_rew[0]) for a in agents]
        shared = float(self._scenario.final_rew[0])
        term, trunc = bool(terminated[0]), bool(truncated[0])
        rewards, infos = {}, {}
        for i, agent in enumerate(agents):
            common = (shared + float(agent.agent_collision_rew[0])) / n
            vec = np.array([(g if self.shared_rew or k == i else 0.0) + common for k, g in enumerate(goal)])
            rewards[agent.name] = float(rews[agent.name][0])
            infos[agent.name] = {"reward_vector": vec, "task_names": self.task_names, "success": term}
        if term or trunc:
            self.agents = []
        return (self._obs(obs), rewards, dict.fromkeys(self.possible_agents, term),
                dict.fromkeys(self.possible_agents, trunc and not term), infos)

    def close(self) -> None:
        pass


def make_env(num_agents: int = 3, **kwargs: Any) -> VmasNavigation:
    """``--env vmas_navigation:make_env`` (tdec's user-environment hook)."""
    return VmasNavigation(num_agents=num_agents, **kwargs)
