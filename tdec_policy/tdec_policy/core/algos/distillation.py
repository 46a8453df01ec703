"""Distillation baseline (Omidshafiei et al., 2017, as the paper's "Distillation").

Design, adapted to tasks that are reward components of one environment:

* Phase 1 (the first ``distill_fraction`` of the episodes): M task-specific teachers per agent,
  Q_k^i(s_i, a_i) over the agent's own actions, each learned by independent DQN on its own
  reward r_k^i alone: y = r_k^i + gamma * max_a Q_k^i'(s'_i, a). In episode e agent i acts
  epsilon-greedy on its teacher (e // M^i) mod M (``distill_teachers`` "combinations", the
  default: every combination of the agents' teachers in turn), or every agent on teacher e mod M
  ("same"), so every teacher collects the data of its task-specific policy; all teachers learn
  off-policy from the shared replay.
* Phase 2: one student Q^i per agent is regressed onto the teachers by policy distillation,
  KL(softmax(Q_k^i(s_i)/T) || softmax(Q^i(s_i))), T = ``distill_temperature``. Which teacher k
  (``distill_match``): "mean", the mean over all M teachers on every replayed state (Rusu et
  al.'s multi-task distillation, the config's default); or "driver", the teacher that drove
  agent i in the transition's phase-1 episode, each transition thus labelled by its own task as
  in Omidshafiei et al.'s task-specific memories; the replay then keeps the phase-1 memory
  (phase 2 adds nothing); or "max" (A's default), the teachers composed by their maximum,
  softmax(max_k Q_k^i(s_i, .)/T), the composition of value functions for a task that is solved by
  solving any one of the sub-tasks (Van Niekerk et al., 2019): on A an agent's holistic reward is
  +4 on either target and -2 elsewhere, one such disjunction. The student acts (epsilon-greedy)
  and is what evaluation runs in both phases (it is untrained in phase 1, so only the final
  performance is comparable, as in the paper).

The N*M teachers are one ensemble and the N students another; one Adam optimises both (each
phase's loss touches only its own networks).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tdec_policy.core.algos.value import ValueLearner
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.nets import EnsembleMLP, mlp_forward_numpy, numpy_views
from tdec_policy.core.replay import Batch
from tdec_policy.core.spec import EnvSpec

DISTILL_TEACHERS = ("same", "combinations")
DISTILL_MATCH = ("mean", "driver", "max")


class Distillation(ValueLearner):
    """Task-specific teachers (phase 1), then KL distillation into one student per agent."""

    acting_networks = ("student",)  # the teachers only drive phase-1 exploration
    reads = ValueLearner.reads | {"distill_fraction", "distill_temperature", "distill_teachers", "distill_match"}

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int) -> None:
        if cfg.distill_teachers not in DISTILL_TEACHERS:
            raise ValueError(f"distill_teachers must be one of {DISTILL_TEACHERS}, not {cfg.distill_teachers!r}")
        if cfg.distill_match not in DISTILL_MATCH:
            raise ValueError(f"distill_match must be one of {DISTILL_MATCH}, not {cfg.distill_match!r}")
        super().__init__(spec, cfg, seed, holistic=False)
        self._student_numpy = numpy_views([(layer.weight, layer.bias) for layer in self.online["student"].layers])
        self._teachers = torch.zeros(self.num_agents, dtype=torch.long)  # each agent's teacher this episode
        # The teacher that drove each agent in each replay row (-1: not a phase-1 row).
        self.drivers = np.full((self.buffer.capacity, self.num_agents), -1, np.int64)

    @property
    def phase(self) -> int:
        return 1 if self.progress < self.cfg.distill_fraction else 2

    def _build_networks(self) -> dict[str, nn.Module]:
        d, a, h = self.spec.obs_dim, self.num_actions, self.cfg.hidden_sizes
        return {
            "q": EnsembleMLP(self.num_agents * self.num_tasks, d, a, h),  # teachers Q_k^i
            "student": EnsembleMLP(self.num_agents, d, a, h),
        }

    def begin_episode(self, episode: int) -> None:
        m, agents = self.num_tasks, torch.arange(self.num_agents)
        power = agents if self.cfg.distill_teachers == "combinations" else torch.zeros_like(agents)
        self._teachers = (episode // m**power) % m

    def add_transition(self, obs, act, reward, next_obs, next_act, terminated) -> None:
        """Label phase-1 rows with their driving teachers; under "driver" phase 2 keeps that memory."""
        if self.phase == 2 and self.cfg.distill_match == "driver":
            return
        slot = self.buffer.add(obs, act, reward, next_obs, next_act, terminated)
        self.drivers[slot] = self._teachers.numpy() if self.phase == 1 else -1

    def replay_state(self) -> dict:
        """The replay with each row's driving teachers, so a resumed phase 2 distils the same labels."""
        return {**super().replay_state(), "drivers": torch.from_numpy(self.drivers.copy())}

    def load_replay_state(self, state: dict) -> None:
        super().load_replay_state(state)
        self.drivers[:] = state["drivers"].numpy() if "drivers" in state else -1

    def _greedy(self, q_sum: torch.Tensor) -> np.ndarray:
        return q_sum.argmax(-1).numpy()

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Phase 1 exploration follows the episode's teacher; otherwise the student acts."""
        if explore and self.phase == 1:
            q = self.sub_q_numpy(obs)[np.arange(self.num_agents), self._teachers.numpy(), :]
        else:
            q = mlp_forward_numpy(self._student_numpy, np.asarray(obs, np.float32)[:, None, :])[:, 0]
        return self._epsilon_greedy(torch.from_numpy(q), explore)

    def _loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        obs = batch.obs.transpose(0, 1)
        if self.phase == 1:
            n, m = self.num_agents, self.num_tasks
            b = obs.shape[1]
            q = self.sub_q(self.online["q"], obs)
            idx = batch.act.t().reshape(n, 1, b, 1).expand(n, m, b, 1)
            q_taken = q.gather(-1, idx).squeeze(-1)
            with torch.no_grad():
                q_next = self.sub_q(self.target["q"], batch.next_obs.transpose(0, 1)).amax(-1)
                not_done = (1.0 - batch.terminated).t().unsqueeze(1)
                y = batch.reward.permute(1, 2, 0) + self.cfg.gamma * not_done * q_next
                self._watch_targets(batch.reward, y)
            per_member = (q_taken - y).square().mean(-1)
            return per_member.sum(), per_member.mean(0)
        with torch.no_grad():
            q_teachers = self.sub_q(self.online["q"], obs)  # [N, M, B, A]
        log_student = torch.log_softmax(self.online["student"](obs), -1)  # [N, B, A]
        if self.cfg.distill_match == "max":
            return self._max_composition_loss(q_teachers, log_student)
        teacher = torch.softmax(q_teachers / self.cfg.distill_temperature, -1)
        log_student = log_student.unsqueeze(1)  # [N, 1, B, A]
        kl = (teacher * (teacher.clamp_min(1e-12).log() - log_student)).sum(-1)  # [N, M, B]
        if self.cfg.distill_match == "mean":
            per_task = kl.mean(-1).sum(0)
            return per_task.mean(), per_task
        driver = torch.from_numpy(self.drivers[batch.slots].T)  # [N, B]
        if not bool((driver >= 0).all()):
            raise RuntimeError("distill_match='driver' sampled a replay row without its phase-1 teacher")
        kl_driver = kl.gather(1, driver.unsqueeze(1)).squeeze(1)  # [N, B]
        rows = torch.bincount(driver.flatten(), minlength=self.num_tasks).clamp_min(1)
        per_task = torch.zeros(self.num_tasks).index_add_(0, driver.flatten(), kl_driver.flatten()) / rows
        return kl_driver.mean(-1).sum(), per_task

    def _max_composition_loss(
        self, q_teachers: torch.Tensor, log_student: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """KL from softmax(max_k Q_k / T) to the student; each row's KL is reported under the task
        whose teacher values the state most (the teacher the maximum follows there)."""
        composed = torch.softmax(q_teachers.amax(1) / self.cfg.distill_temperature, -1)  # [N, B, A]
        kl = (composed * (composed.clamp_min(1e-12).log() - log_student)).sum(-1)  # [N, B]
        leader = q_teachers.amax(-1).argmax(1).flatten()  # [N * B]
        rows = torch.bincount(leader, minlength=self.num_tasks).clamp_min(1)
        per_task = torch.zeros(self.num_tasks).index_add_(0, leader, kl.detach().flatten()) / rows
        return kl.mean(-1).sum(), per_task
