"""Experience replay that keeps the per-task reward VECTOR of every agent.

Task-decomposed learners train each sub-critic / sub-Q on its own reward r_k, so the buffer
stores ``reward[N, M]`` per transition; holistic learners sum the last axis when they sample.
Storage is preallocated numpy (a ring), so ``add`` and ``sample`` are O(1) in the fill level
and allocate nothing but the sampled batch. ``next_act`` holds the actions the peers actually
took at t+1, which MADPG's critic targets use as a'_{-i} (eq. 33) under
``peer_next_actions="replay"`` (the default computes them with the target actors instead); because
those are known only one step later, :class:`TransitionStager` holds each transition until its
successor's actions are chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class Batch:
    """A sampled mini-batch as torch tensors (views on the sampled numpy copies, no extra copy)."""

    obs: torch.Tensor  # [B, N, D] float32
    act: torch.Tensor  # [B, N, A] float32 (continuous) or [B, N] int64 (discrete)
    reward: torch.Tensor  # [B, N, M] float32
    next_obs: torch.Tensor  # [B, N, D] float32
    next_act: torch.Tensor  # like act
    terminated: torch.Tensor  # [B, N] float32, 1 where the episode ended without bootstrap
    slots: np.ndarray | None = None  # [B] buffer rows sampled, for learners that keep per-row labels


class ReplayBuffer:
    """Ring buffer of multi-agent transitions with reward vectors and a seeded sampler.

    All fields live side by side in one float32 array ``data[C, N, W]`` (discrete action
    indices are exact in float32), so a sample is ONE fancy-index gather; ``obs``, ``act``, ...
    are views of it.
    """

    def __init__(
        self,
        capacity: int,
        num_agents: int,
        obs_dim: int,
        num_tasks: int,
        act_dim: int | None,
        seed: int = 0,
    ) -> None:
        """``act_dim=None`` stores discrete action indices; otherwise float vectors of that size."""
        if capacity <= 0:
            raise ValueError("replay capacity must be positive")
        self.capacity = int(capacity)
        self.num_agents = num_agents
        self.obs_dim = obs_dim
        self.num_tasks = num_tasks
        self.act_dim = act_dim
        self.discrete = act_dim is None
        a = 1 if act_dim is None else act_dim
        widths = {"obs": obs_dim, "act": a, "reward": num_tasks, "next_obs": obs_dim, "next_act": a, "terminated": 1}
        self._slices: dict[str, slice] = {}
        offset = 0
        for name, w in widths.items():
            self._slices[name] = slice(offset, offset + w)
            offset += w
        self.data = np.zeros((capacity, num_agents, offset), np.float32)
        self.obs = self.data[:, :, self._slices["obs"]]
        self.next_obs = self.data[:, :, self._slices["next_obs"]]
        self.reward = self.data[:, :, self._slices["reward"]]
        self.terminated = self.data[:, :, self._slices["terminated"].start]
        act_view = self._slices["act"].start if self.discrete else self._slices["act"]
        next_act_view = self._slices["next_act"].start if self.discrete else self._slices["next_act"]
        self.act = self.data[:, :, act_view]
        self.next_act = self.data[:, :, next_act_view]
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        next_act: np.ndarray,
        terminated: np.ndarray | bool,
    ) -> int:
        """Store one joint transition (arrays shaped [N, ...]); returns the slot it went to."""
        i = self.pos
        self.obs[i] = obs
        self.act[i] = act
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.next_act[i] = next_act
        self.terminated[i] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def sample(self, batch_size: int) -> Batch:
        """Uniform sample with replacement (as DQN/DDPG do) from the seeded generator."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        rows = torch.from_numpy(self.data[idx])
        sl = self._slices
        if self.discrete:
            act = rows[:, :, sl["act"].start].long()
            next_act = rows[:, :, sl["next_act"].start].long()
        else:
            act, next_act = rows[:, :, sl["act"]], rows[:, :, sl["next_act"]]
        return Batch(
            obs=rows[:, :, sl["obs"]],
            act=act,
            reward=rows[:, :, sl["reward"]],
            next_obs=rows[:, :, sl["next_obs"]],
            next_act=next_act,
            terminated=rows[:, :, sl["terminated"].start],
            slots=idx,
        )

    def state_dict(self) -> dict:
        """Filled part, ring position and sampler state, as tensors/primitives for ``weights_only``."""
        return {
            "data": torch.from_numpy(self.data[: self.size].copy()),
            "capacity": self.capacity,
            "pos": self.pos,
            "size": self.size,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a buffer saved by :meth:`state_dict` (shapes must match this buffer's)."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} != {self.capacity}")
        data = state["data"].numpy()
        if data.shape[1:] != self.data.shape[1:]:
            raise ValueError(f"replay rows have shape {data.shape[1:]}, expected {self.data.shape[1:]}")
        n = int(state["size"])
        self.data[:n] = data
        self.size = n
        self.pos = int(state["pos"])
        self.rng.bit_generator.state = state["rng"]


Sink = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


class TransitionStager:
    """Holds transition t until a_{t+1} is chosen, then passes it on with ``next_act = a_{t+1}``.

    ``sink(obs, act, reward, next_obs, next_act, terminated)`` receives complete transitions
    (a learner's ``add_transition``). At a termination nothing is bootstrapped, so the
    transition goes out at once (next_act is irrelevant and left zero). At a truncation the
    caller passes the actions the current policy outputs at s'_T (``bootstrap_act``), since no
    later actions will be taken.
    """

    def __init__(self, sink: Sink, zero_act: np.ndarray) -> None:
        self.sink = sink
        self._pending: tuple[np.ndarray, ...] | None = None
        self._zero_act = zero_act

    @property
    def pending(self) -> bool:
        return self._pending is not None

    def stage(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        bootstrap_act: np.ndarray | None = None,
    ) -> None:
        """Accept transition t; passed on now if it ended the episode, else at :meth:`complete`."""
        if self._pending is not None:
            raise RuntimeError("previous transition was never completed with its next actions")
        if np.all(terminated):
            self.sink(obs, act, reward, next_obs, self._zero_act, terminated)
        elif bootstrap_act is not None:
            self.sink(obs, act, reward, next_obs, bootstrap_act, terminated)
        else:
            self._pending = (obs.copy(), act.copy(), reward.copy(), next_obs.copy(), terminated.copy())

    def complete(self, next_act: np.ndarray) -> None:
        """Pass on the pending transition now that the actions a_{t+1} are known (no-op if none)."""
        if self._pending is None:
            return
        obs, act, reward, next_obs, terminated = self._pending
        self._pending = None
        self.sink(obs, act, reward, next_obs, next_act, terminated)

    def state_dict(self) -> dict:
        if self._pending is None:
            return {"pending": None}
        return {"pending": [torch.from_numpy(np.asarray(a)) for a in self._pending]}

    def load_state_dict(self, state: dict) -> None:
        pending = state.get("pending")
        self._pending = None if pending is None else tuple(t.numpy().copy() for t in pending)
