"""The learner interface shared by every algorithm, and what they all need around it.

A learner is built from an :class:`~tdec_policy.core.spec.EnvSpec` and an
:class:`~tdec_policy.core.config.AlgoConfig` and speaks stacked numpy arrays, one row per agent:

* ``act(obs[N, D], explore) -> actions`` ([N] indices or [N, A] vectors in [-1, 1]);
* ``add_transition(obs, act, reward[N, M_env], next_obs, next_act, terminated[N])`` stores a
  complete transition (the ROS trainer assembles these from messages), while ``stager`` does
  the same for an env loop where a_{t+1} is only known one step later;
* ``bootstrap_actions(next_obs)`` gives the ``next_act`` of a transition cut by truncation;
* ``train_step()`` after every env step runs ``utd`` updates once ``learning_starts``
  transitions are stored (Algorithms 1-2 update every step);
* ``set_progress(fraction)`` drives the linear exploration decay;
* ``state_dict()`` / ``load_state_dict()`` hold networks, optimisers, counters and RNG streams
  as tensors and primitives only, so checkpoints load with ``torch.load(weights_only=True)``.

The buffer always keeps the env's full reward vector; holistic learners (``holistic=True``: maq,
madpg, vdn, qmix) sum it to M = 1 when they sample, so "TDec or not" is only M and that sum.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ClassVar

import numpy as np
import torch

from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.replay import Batch, ReplayBuffer, TransitionStager
from tdec_policy.core.spec import EnvSpec


@contextmanager
def seeded_torch(seed: int) -> Iterator[None]:
    """Run a block (network construction) on torch's RNG seeded with ``seed``, then restore it."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


class Learner(ABC):
    """Base of all algorithms: replay, exploration schedule, update cadence, RNG and state."""

    name: str = ""  # set from the registry key by make_algo
    discrete: bool = True  # chooses action indices (value-based) or vectors (actor-critic)
    uses_state_index: bool = False  # observations are replaced by state_index(agent) (tabular)
    acting_networks: ClassVar[tuple[str, ...]] = ()  # the online networks act() reads; the others only train
    # AlgoConfig fields this learner reads (the registry refuses overrides of any other).
    reads: ClassVar[frozenset[str]] = frozenset(
        {"batch_size", "buffer_size", "explore_decay_fraction", "learning_starts", "utd", "bootstrap_truncation"})

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        self.spec = spec
        self.cfg = cfg
        self.seed = seed
        self.holistic = holistic
        self.num_agents = spec.num_agents
        self.num_tasks = 1 if holistic else spec.num_tasks
        self.task_names = ("holistic",) if holistic else spec.task_names
        self.rng = np.random.default_rng(seed)
        self.updates = 0
        self.env_steps = 0
        self.progress = 0.0
        self._update_debt = 0.0
        self.buffer = self._make_buffer(seed + 1)
        self.stager = TransitionStager(self.add_transition, np.zeros_like(self.buffer.act[0]))
        self.last_metrics: dict[str, float] = {}

    def _make_buffer(self, seed: int) -> ReplayBuffer:
        act_dim = None if self.discrete else self.spec.act_dim
        obs_dim = 1 if self.uses_state_index else self.spec.obs_dim
        return ReplayBuffer(
            self.cfg.buffer_size, self.num_agents, obs_dim, self.spec.num_tasks, act_dim, seed=seed
        )

    # ---- acting -------------------------------------------------------------------------

    @abstractmethod
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Joint action for stacked observations [N, D]; ``explore`` adds the behaviour noise."""

    def bootstrap_actions(self, next_obs: np.ndarray) -> np.ndarray:
        """The joint action stored as ``next_act`` of a transition after which the episode was cut.

        At a truncation (time limit, or some agents still running) no action will ever be taken
        at s'_T, so the peers' next actions are their deterministic policies' outputs there
        (exploration off). The env loop (:mod:`~tdec_policy.core.rollout`) and the ROS trainer
        both ask this method, so the rule has one home.
        """
        return self.act(next_obs, explore=False)

    def cut_transition(self, next_obs: np.ndarray, terminated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(next_act, terminated) stored for a transition after which the episode was cut, not terminated.

        With ``bootstrap_truncation`` (the default) the time limit is not part of the task: the
        targets bootstrap from s'_T with :meth:`bootstrap_actions`. Without it the cut ends the
        return like a termination (values become sums over the remaining steps, bounded by the
        episode length). The env loop and the ROS trainer both ask here.
        """
        next_act = self.bootstrap_actions(next_obs)
        if self.cfg.bootstrap_truncation:
            return next_act, terminated
        return next_act, np.ones_like(terminated)

    def begin_episode(self, episode: int) -> None:  # noqa: B027 -- optional hook, most learners need nothing
        """Called before each training episode; distillation picks its acting teacher here."""

    def set_progress(self, fraction: float) -> None:
        """Tell the learner how far the run is (0..1) for the linear exploration decay."""
        self.progress = float(min(max(fraction, 0.0), 1.0))

    def _decayed(self, start: float, end: float) -> float:
        span = self.cfg.explore_decay_fraction
        frac = 1.0 if span <= 0 else min(self.progress / span, 1.0)
        return start + (end - start) * frac

    # ---- data and updates ---------------------------------------------------------------

    def add_transition(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        next_act: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store one complete joint transition (``reward`` is the env's [N, M_env] vector)."""
        self.buffer.add(obs, act, reward, next_obs, next_act, terminated)

    def train_step(self) -> dict[str, float]:
        """Count one env step and run the updates it is owed under the update-to-data ratio."""
        self.env_steps += 1
        if len(self.buffer) < max(self.cfg.learning_starts, 1):
            return {}
        self._update_debt += self.cfg.utd
        metrics: dict[str, float] = {}
        while self._update_debt >= 1.0:
            self._update_debt -= 1.0
            metrics = self.update()
            self.updates += 1
        if metrics:
            self.last_metrics = metrics
        return metrics

    def sample(self) -> Batch:
        """A mini-batch whose reward is summed to [B, N, 1] when the learner is holistic."""
        batch = self.buffer.sample(self.cfg.batch_size)
        if self.holistic:
            batch.reward = batch.reward.sum(-1, keepdim=True)
        return batch

    @abstractmethod
    def update(self) -> dict[str, float]:
        """One gradient (or table) update; returns scalar losses for logging."""

    # ---- export -------------------------------------------------------------------------

    def export_actors(self) -> list[dict[str, torch.Tensor]] | None:
        """Per-robot plain ``Actor`` state dicts (actor-critic learners only)."""
        return None

    # ---- state --------------------------------------------------------------------------

    @abstractmethod
    def _modules_state(self) -> dict:
        """Networks and optimisers of the concrete algorithm."""

    @abstractmethod
    def _load_modules_state(self, state: dict) -> None:
        """Inverse of :meth:`_modules_state`."""

    def _network_slices(self) -> dict[str, slice]:
        """Each online network's slice of the flat parameter tensor ``_theta`` (flat-parameter learners)."""
        raise NotImplementedError(f"{type(self).__name__} keeps no flat parameters")

    def model_state(self, acting_only: bool = False) -> dict:
        """The online weights (with ``acting_only`` those :meth:`act` reads): no optimiser state, target
        networks, RNG or replay; a finished run's published model (:func:`~tdec_policy.core.checkpoint.save_model`)."""
        return {"networks": {name: self._theta[sl].clone() for name, sl in self._network_slices().items()
                             if not acting_only or name in self.acting_networks}}

    def load_model_state(self, state: dict, actors: list[dict[str, torch.Tensor]]) -> None:
        """Inverse of :meth:`model_state` (``actors``: the file's :meth:`export_actors`); the target networks
        start equal to the online ones."""
        slices = self._network_slices()
        with torch.no_grad():
            for name, weights in state["networks"].items():
                if name not in slices or weights.shape != self._theta[slices[name]].shape:
                    raise ValueError(f"the model's {name!r} network ({weights.numel()} parameters) does not fit "
                                     f"this {self.name} (different agent count, tasks or hidden sizes?)")
                self._theta[slices[name]].copy_(weights)
            self._theta_target.copy_(self._theta)

    def state_dict(self, include_replay: bool = False) -> dict:
        """Everything needed to continue learning, as tensors and primitives only."""
        state = {
            "modules": self._modules_state(),
            "counters": {
                "updates": self.updates,
                "env_steps": self.env_steps,
                "progress": self.progress,
                "update_debt": self._update_debt,
            },
            "rng": self.rng.bit_generator.state,
            "stager": self.stager.state_dict(),
        }
        if include_replay:
            state.update(self.replay_state())
        return state

    def replay_state(self) -> dict:
        """The replay and the transition waiting for its successor (``replay.pt``'s content)."""
        return {"replay": self.buffer.state_dict(), "stager": self.stager.state_dict()}

    def load_replay_state(self, state: dict) -> None:
        """Inverse of :meth:`replay_state`."""
        self.buffer.load_state_dict(state["replay"])
        self.stager.load_state_dict(state["stager"])

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (replay only if it was included)."""
        self._load_modules_state(state["modules"])
        c = state["counters"]
        self.updates = int(c["updates"])
        self.env_steps = int(c["env_steps"])
        self.progress = float(c["progress"])
        self._update_debt = float(c["update_debt"])
        self.rng.bit_generator.state = state["rng"]
        if "replay" in state:
            self.load_replay_state(state)


LearnerFactory = Callable[[EnvSpec, AlgoConfig, int], Learner]
