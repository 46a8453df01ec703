"""MAPPO-TDec: on-policy PPO with one value head per sub-task, and its holistic twin MAPPO.

Not in the paper: a learner beyond it, keeping its idea (one value per sub-task, each robot's
policy acting on their sum) with MAPPO's recipe (Yu et al., 2022):

* One policy and one value network shared by the identical robots; each sees its observation,
  normalised by running statistics, and (``ppo_agent_id``) a one-hot of its robot id. With
  ``ppo_sort_inputs`` (the default) the policy sees the targets and peers in order of distance
  (:class:`~tdec_policy.core.nets.EgocentricOrder`, with its own normaliser): the symmetry that lets
  the shared policy learn which robot takes which target. The value heads keep the world's order. With
  ``ppo_central_value`` the value network sees every robot's observation (a centralised critic).
* Policy: a Gaussian around ``tanh(mlp(x))`` with a learned state-independent std; the env clips
  the sample to [-1, 1]. Deployed, a robot acts with the mean, i.e. a plain tdec ``Actor``: the
  observation normaliser and the id are folded into the first layer (:meth:`MAPPO.export_actors`),
  so the agent and deploy nodes run it unchanged. With ``ppo_hold_radius`` > 0 the policy is residual: its mean
  is ``clip(tanh(mlp(x)) + hold(o), -1, 1)``, ``hold`` the steering law of ``tdec reference`` towards the
  robot's nearest target (``ppo_hold_target="assigned"``: its target in the reference's robot-to-target
  assignment) within that radius (:class:`~tdec_policy.core.nets.HoldTerm`, exported with the actor).
* Values: M heads V_k^i (one per sub-task k, trained on r_k^i), each with its own running
  return normaliser (``ppo_value_norm``). The holistic twin has one head on R^i = sum_k r_k^i.
* Advantage of robot i: A^i = sum_k GAE_k^i, with GAE_k^i = sum_l (gamma lambda)^l delta_k,t+l and
  delta_k,t = r_k,t + gamma V_k(s_t+1) - V_k(s_t); normalised over the rollout, then PPO's clipped
  surrogate for ``ppo_epochs`` epochs of ``ppo_minibatches`` mini-batches.
* Rollouts: the env loop (:mod:`~tdec_policy.core.rollout`) feeds transitions as for every learner;
  once ``ppo_rollout_steps`` joint transitions are stored and an episode has ended, one update uses
  them all and drops them, so every transition learned from was taken by the current policy.
  A rollout of K episodes stepped one after another holds the same data as K envs stepped together.
  A time-limit cut bootstraps from V(s'_T) (``bootstrap_truncation``), as the other learners do.

``update_impl="reference"`` computes the same update with loops over robots, tasks and steps and
``torch.distributions`` (tests hold the two to the same numbers).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from tdec_policy.core.algos.base import Learner, seeded_torch
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.errors import UserError
from tdec_policy.core.nets import EgocentricOrder, HoldTerm, actor_forward_numpy
from tdec_policy.core.optim import flat_adam_state, load_flat_adam_state
from tdec_policy.core.replay import ReplayBuffer
from tdec_policy.core.spec import EnvSpec
from tdec_policy.core.steering import STEER_KD, STEER_KP

UPDATE_IMPLS = ("fused", "reference")
HOLD_TARGETS = ("nearest", "assigned")
_LOG_2PI = math.log(2.0 * math.pi)


class LayoutSettingError(UserError, ValueError):
    """``ppo_sort_inputs`` or ``ppo_hold_radius`` on a world whose observations name no targets (``tdec`` says
    it in one line, exit 2)."""


def mlp(sizes: list[int]) -> nn.Sequential:
    """ReLU MLP over ``sizes`` (no output activation)."""
    layers: list[nn.Module] = []
    for j in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[j], sizes[j + 1]))
        if j < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class RunningMoments:
    """Running mean and variance of vectors (Chan et al.'s parallel merge, as gymnasium's RunningMeanStd)."""

    def __init__(self, dim: int) -> None:
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        """Merge the rows of ``x`` [B, dim]."""
        x = np.asarray(x, np.float64).reshape(-1, self.mean.shape[0])
        n, mean, var = len(x), x.mean(0), x.var(0)
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta**2 * self.count * n / total) / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + 1e-8)

    def state_dict(self) -> dict:
        return {"mean": torch.from_numpy(self.mean.copy()), "var": torch.from_numpy(self.var.copy()),
                "count": float(self.count)}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var = state["mean"].numpy().copy(), state["var"].numpy().copy()
        self.count = float(state["count"])


def check_config(cfg: AlgoConfig) -> None:
    """Refuse settings MAPPO cannot run with (a ValueError naming the field)."""
    if cfg.update_impl not in UPDATE_IMPLS:
        raise ValueError(f"update_impl must be one of {UPDATE_IMPLS}, not {cfg.update_impl!r}")
    positive = {"ppo_rollout_steps": cfg.ppo_rollout_steps, "ppo_epochs": cfg.ppo_epochs,
                "ppo_minibatches": cfg.ppo_minibatches, "ppo_lr": cfg.ppo_lr}
    for name, value in positive.items():
        if value <= 0:
            raise ValueError(f"{name} must be positive, not {value}")
    if not 0.0 < cfg.ppo_clip < 1.0:
        raise ValueError(f"ppo_clip must be in (0, 1), not {cfg.ppo_clip}")
    if not 0.0 <= cfg.gae_lambda <= 1.0:
        raise ValueError(f"gae_lambda must be in [0, 1], not {cfg.gae_lambda}")
    if not 0.0 <= cfg.gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], not {cfg.gamma}")
    if cfg.ppo_entropy < 0.0 or cfg.ppo_max_grad_norm < 0.0 or cfg.ppo_hold_radius < 0.0:
        raise ValueError("ppo_entropy, ppo_max_grad_norm and ppo_hold_radius must be >= 0")
    if cfg.ppo_hold_target not in HOLD_TARGETS:
        raise ValueError(f"ppo_hold_target must be one of {HOLD_TARGETS}, not {cfg.ppo_hold_target!r}")
    if not cfg.ppo_hidden_sizes or min(cfg.ppo_hidden_sizes) < 1:
        raise ValueError(f"ppo_hidden_sizes must be positive widths, not {cfg.ppo_hidden_sizes}")


class MAPPO(Learner):
    """MAPPO-TDec (``holistic=False``, M value heads) or MAPPO (one value on the summed reward)."""

    discrete = False
    reads: ClassVar[frozenset[str]] = frozenset({
        "gamma", "gae_lambda", "bootstrap_truncation", "update_impl", "ppo_lr", "ppo_rollout_steps",
        "ppo_epochs", "ppo_minibatches", "ppo_clip", "ppo_entropy", "ppo_max_grad_norm", "ppo_hidden_sizes",
        "ppo_log_std_init", "ppo_agent_id", "ppo_central_value", "ppo_sort_inputs", "ppo_obs_norm",
        "ppo_value_norm", "ppo_hold_radius", "ppo_hold_target"})

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        if not spec.continuous:
            raise ValueError("mappo/mappo_tdec need a continuous (Box) action space")
        check_config(cfg)
        try:
            self.order = EgocentricOrder.from_layout(spec.obs_layout) if cfg.ppo_sort_inputs else None
        except ValueError as exc:
            raise LayoutSettingError(f"ppo_sort_inputs: {exc}; set ppo_sort_inputs=false for other worlds") from None
        try:
            self.hold = (HoldTerm.from_layout(spec.obs_layout, cfg.ppo_hold_radius, STEER_KP, STEER_KD,
                                              assigned=cfg.ppo_hold_target == "assigned")
                         if cfg.ppo_hold_radius > 0 else None)
        except ValueError as exc:
            raise LayoutSettingError(f"ppo_hold_radius: {exc}; set ppo_hold_radius=0 for other worlds") from None
        super().__init__(spec, cfg, seed, holistic)
        n, d, a, m = self.num_agents, spec.obs_dim, spec.act_dim, self.num_tasks
        self._ids = np.eye(n, dtype=np.float32) if cfg.ppo_agent_id else np.zeros((n, 0), np.float32)
        actor_in = d + self._ids.shape[1]
        critic_in = (n * d if cfg.ppo_central_value else d) + self._ids.shape[1]
        hidden = list(cfg.ppo_hidden_sizes)
        with seeded_torch(seed):
            self.actor = mlp([actor_in, *hidden, a])
            self.critic = mlp([critic_in, *hidden, m])
            self.log_std = nn.Parameter(torch.full((a,), float(cfg.ppo_log_std_init)))
        self._params = [*self.actor.parameters(), self.log_std, *self.critic.parameters()]
        self.opt = torch.optim.Adam(self._params, lr=cfg.ppo_lr, eps=1e-5)
        self.obs_norm = RunningMoments(d)  # the raw observation (the value network's input)
        self.actor_norm = RunningMoments(d)  # the policy's input, in egocentric order if sorted
        self.value_norm = RunningMoments(m)
        self._cut = np.zeros(self.buffer.capacity, bool)  # episode cut after this transition (not terminated)
        self._cut_next = False
        self._episode_ended = False
        self._last_losses: tuple[list[float], float] = ([0.0] * self.num_tasks, 0.0)
        self._fold_actors()

    def _make_buffer(self, seed: int) -> ReplayBuffer:
        """The rollout: ``ppo_rollout_steps`` joint transitions, with room for the episode that crosses it."""
        return ReplayBuffer(2 * self.cfg.ppo_rollout_steps, self.num_agents, self.spec.obs_dim, self.spec.num_tasks,
                            self.spec.act_dim, seed=seed)

    # ---- acting -------------------------------------------------------------------------

    def _fold_actors(self) -> None:
        """Per-robot actor weights [N, in, out] on the raw observation: normaliser and id folded in."""
        linears = [m for m in self.actor if isinstance(m, nn.Linear)]
        d = self.spec.obs_dim
        w0 = linears[0].weight.detach().double().numpy()  # [H, d + ids]
        b0 = linears[0].bias.detach().double().numpy()
        norm = self.actor_norm if self.order is not None else self.obs_norm
        mean, std = (norm.mean, norm.std) if self.cfg.ppo_obs_norm else (np.zeros(d), np.ones(d))
        w_obs = w0[:, :d] / std  # [H, d]
        bias = b0 - w_obs @ mean + self._ids.astype(np.float64) @ w0[:, d:].T  # [N, H]
        n = self.num_agents
        first = (np.broadcast_to(w_obs.T, (n, *w_obs.T.shape)).astype(np.float32).copy(),
                 bias[:, None, :].astype(np.float32))
        rest = [(np.broadcast_to(lin.weight.detach().numpy().T, (n, lin.in_features, lin.out_features)).copy(),
                 np.broadcast_to(lin.bias.detach().numpy(), (n, 1, lin.out_features)).copy()) for lin in linears[1:]]
        self._actor_np = [first, *rest]
        self._std = self.std  # acting's noise scale, refreshed with the folded weights

    @property
    def std(self) -> np.ndarray:
        return self.log_std.detach().exp().numpy()

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """The policy mean tanh(mlp(x)) [N, A] (plus the hold, clipped); exploring, a Gaussian sample around it
        (the env clips it)."""
        mean = self._mean(obs)
        if not explore:
            return mean
        return (mean + self._std * self.rng.standard_normal(mean.shape)).astype(np.float32)

    def log_prob(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """log pi(act | obs) [N] of the current policy (float64) for each robot's observation [N, D] and action
        [N, A], as the agents compute it for their samples: the ROS trainer compares the two."""
        mean = self._mean(obs)
        std = self._std.astype(np.float64)
        z = (np.asarray(act, np.float64) - mean) / std
        return (-0.5 * z**2 - np.log(std) - 0.5 * _LOG_2PI).sum(-1)

    def _mean(self, obs: np.ndarray) -> np.ndarray:
        """The policy mean [N, A] for each robot's raw observation [N, D], as the exported actors compute it."""
        raw = np.asarray(obs, np.float32)
        mean = actor_forward_numpy(self._actor_np, self._policy_view(raw)[:, None, :])[:, 0]
        return mean if self.hold is None else np.clip(mean + self.hold(raw), -1.0, 1.0)

    def break_rollout(self) -> None:
        """The next transition does not follow the last one stored (the ROS trainer dropped those between):
        GAE must not run across the gap, so the stored one bootstraps from its V(s')."""
        if len(self.buffer):
            self._cut[(self.buffer.pos - 1) % self.buffer.capacity] = True

    def _policy_view(self, obs: np.ndarray) -> np.ndarray:
        """The observations [..., D] as the policy reads them (egocentric order if sorted)."""
        return obs if self.order is None else self.order(obs)

    def cut_transition(self, next_obs: np.ndarray, terminated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As the base, and mark the transition: GAE must not run across the cut into the next episode."""
        self._cut_next = True
        return super().cut_transition(next_obs, terminated)

    # ---- data and updates ---------------------------------------------------------------

    def add_transition(self, obs: np.ndarray, act: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
                       next_act: np.ndarray, terminated: np.ndarray) -> None:
        slot = self.buffer.add(obs, act, reward, next_obs, next_act, terminated)
        self._cut[slot] = self._cut_next
        self._episode_ended = self._cut_next or bool(np.all(terminated))
        self._cut_next = False

    def train_step(self) -> dict[str, float]:
        """Count one env step; update once a full rollout ends an episode (or the store is full)."""
        self.collect()
        if not self.store_full() and (len(self.buffer) < self.cfg.ppo_rollout_steps or not self._episode_ended):
            return {}
        return self.update_rollout()

    def collect(self) -> None:
        """Count one env step and leave the update to the caller (the ROS trainer, whose rollout is every
        fleet's granted share: see update_rollout)."""
        self.env_steps += 1

    def store_full(self) -> bool:
        """The rollout store holds all it can: the rollout must be learned from now."""
        return len(self.buffer) >= self.buffer.capacity

    def update_rollout(self) -> dict[str, float]:
        """One PPO update on the stored rollout, which it then drops."""
        metrics = self.update()
        self.updates += 1
        self.last_metrics = metrics
        return metrics

    def _normalised(self, obs: torch.Tensor, norm: RunningMoments) -> torch.Tensor:
        if not self.cfg.ppo_obs_norm:
            return obs
        return (obs - torch.as_tensor(norm.mean, dtype=torch.float32)) / torch.as_tensor(norm.std, dtype=torch.float32)

    def _inputs(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor and critic inputs [T, N, .] from raw observations [T, N, D]."""
        t, n, _ = obs.shape
        ids = torch.from_numpy(self._ids).expand(t, n, -1)
        raw = self._normalised(obs, self.obs_norm)
        if self.order is None:
            policy = raw
        else:
            policy = self._normalised(torch.from_numpy(self.order(obs.numpy())), self.actor_norm)
        own = torch.cat([raw, ids], -1)
        critic = own if not self.cfg.ppo_central_value else torch.cat([raw.reshape(t, 1, -1).expand(t, n, -1), ids], -1)
        return torch.cat([policy, ids], -1), critic

    def _rollout(self) -> dict[str, torch.Tensor]:
        """The stored rollout in order, as tensors; holistic learners sum the reward to one task."""
        size, buf = len(self.buffer), self.buffer
        reward = torch.from_numpy(buf.reward[:size].copy())
        if self.holistic:
            reward = reward.sum(-1, keepdim=True)
        terminated = torch.from_numpy(buf.terminated[:size].copy())
        done = torch.maximum(terminated, torch.from_numpy(self._cut[:size, None].astype(np.float32)))
        done[-1] = 1.0  # the rollout's end: bootstrap from V(s'), never run into the next rollout
        obs = buf.obs[:size].copy()
        hold = None if self.hold is None else torch.from_numpy(self.hold(obs))
        return {"obs": torch.from_numpy(obs), "act": torch.from_numpy(buf.act[:size].copy()), "hold": hold,
                "next_obs": torch.from_numpy(buf.next_obs[:size].copy()), "reward": reward,
                "terminated": terminated, "done": done}

    def _values(self, x: torch.Tensor) -> torch.Tensor:
        """Critic output in return units [T, N, M] (denormalised per head)."""
        v = self.critic(x)
        if self.cfg.ppo_value_norm:
            v = v * torch.as_tensor(self.value_norm.std, dtype=torch.float32) + torch.as_tensor(
                self.value_norm.mean, dtype=torch.float32)
        return v

    def update(self) -> dict[str, float]:
        """One PPO update on the stored rollout, by the code ``update_impl`` names; then the rollout is dropped."""
        data = self._rollout()
        metrics = self._update_fused(data) if self.cfg.update_impl == "fused" else self._update_reference(data)
        if self.cfg.ppo_obs_norm:
            obs = data["obs"].numpy().reshape(-1, self.spec.obs_dim)
            self.obs_norm.update(obs)
            if self.order is not None:
                self.actor_norm.update(self.order(obs))
        self._fold_actors()
        self.buffer.pos = self.buffer.size = 0
        self._episode_ended = False
        return metrics

    def _minibatches(self, samples: int) -> list[torch.Tensor]:
        """Every epoch's shuffled mini-batch indices into the T*N samples, from the learner's RNG."""
        out = []
        for _ in range(self.cfg.ppo_epochs):
            perm = torch.from_numpy(self.rng.permutation(samples))
            out.extend(perm.tensor_split(self.cfg.ppo_minibatches))
        return out

    def _step(self, loss: torch.Tensor) -> None:
        self.opt.zero_grad()
        loss.backward()
        if self.cfg.ppo_max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self._params, self.cfg.ppo_max_grad_norm)
        self.opt.step()

    def _targets(self, v: np.ndarray) -> np.ndarray:
        """Value-head regression targets in the heads' normalised units."""
        if not self.cfg.ppo_value_norm:
            return v
        return (v - self.value_norm.mean) / self.value_norm.std

    def _update_fused(self, data: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.cfg
        t, n = data["done"].shape
        x_actor, x_critic = self._inputs(data["obs"])
        _, x_critic_next = self._inputs(data["next_obs"])
        with torch.no_grad():
            old_logp = self._log_prob(x_actor, data["act"], data["hold"])
            v = self._values(x_critic).double().numpy()  # [T, N, M]
            v_next = self._values(x_critic_next).double().numpy()
        reward = data["reward"].double().numpy()
        not_term = 1.0 - data["terminated"].double().numpy()[..., None]
        keep = cfg.gamma * cfg.gae_lambda * (1.0 - data["done"].double().numpy())[..., None]
        delta = reward + cfg.gamma * not_term * v_next - v
        gae = np.zeros_like(delta)
        running = np.zeros_like(delta[0])
        for step in range(t - 1, -1, -1):  # GAE per robot and task at once
            running = delta[step] + keep[step] * running
            gae[step] = running
        returns = gae + v
        if cfg.ppo_value_norm:
            self.value_norm.update(returns.reshape(-1, self.num_tasks))
        adv = gae.sum(-1).reshape(-1)
        adv = torch.from_numpy((adv - adv.mean()) / (adv.std() + 1e-8)).float()
        target = torch.from_numpy(self._targets(returns)).float().reshape(t * n, -1)
        x_actor, x_critic = x_actor.reshape(t * n, -1), x_critic.reshape(t * n, -1)
        act, old_logp = data["act"].reshape(t * n, -1), old_logp.reshape(-1)
        hold = None if data["hold"] is None else data["hold"].reshape(t * n, -1)
        totals, heads = np.zeros(5), np.zeros(self.num_tasks)
        batches = self._minibatches(t * n)
        for idx in batches:
            logp = self._log_prob(x_actor[idx], act[idx], None if hold is None else hold[idx])
            log_ratio = logp - old_logp[idx]
            ratio = log_ratio.exp()
            a = adv[idx]
            policy_loss = -torch.minimum(ratio * a, ratio.clamp(1 - cfg.ppo_clip, 1 + cfg.ppo_clip) * a).mean()
            head_losses = (self.critic(x_critic[idx]) - target[idx]).square().mean(0)  # [M]
            value_loss = head_losses.sum()
            entropy = (self.log_std + 0.5 * (1.0 + _LOG_2PI)).sum()
            self._step(policy_loss + 0.5 * value_loss - cfg.ppo_entropy * entropy)
            with torch.no_grad():
                kl = ((ratio - 1) - log_ratio).mean()
                clipped = ((ratio - 1).abs() > cfg.ppo_clip).float().mean()
            totals += [policy_loss.item(), value_loss.item(), entropy.item(), kl.item(), clipped.item()]
            heads += head_losses.detach().numpy()
        return self._record(totals / len(batches), heads / len(batches))

    def _record(self, totals: np.ndarray, heads: np.ndarray) -> dict[str, float]:
        """Keep an update's mean losses (per value head too) and return them for logging."""
        self._last_losses = (heads.tolist(), float(totals[0]))
        return dict(zip(("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"), totals.tolist(),
                        strict=True))

    def loss_breakdown(self) -> dict[str, list[float]]:
        """Last update's value loss per head (sub-task: its critics) and the shared policy's loss, under the
        actor-critic learners' keys (the trainer node reports them alike)."""
        heads, policy = self._last_losses
        return {"critic_losses": heads, "actor_losses": [policy]}

    def _policy_mean(self, x_actor: torch.Tensor, hold: torch.Tensor | None) -> torch.Tensor:
        """tanh(mlp(x)), plus the hold term and clipped for a residual policy."""
        mean = torch.tanh(self.actor(x_actor))
        return mean if hold is None else (mean + hold).clamp(-1.0, 1.0)

    def _log_prob(self, x_actor: torch.Tensor, act: torch.Tensor, hold: torch.Tensor | None) -> torch.Tensor:
        """log pi(a | x) of the Gaussian around the policy mean, summed over action dims."""
        mean = self._policy_mean(x_actor, hold)
        z = (act - mean) / self.log_std.exp()
        return (-0.5 * z.square() - self.log_std - 0.5 * _LOG_2PI).sum(-1)

    def _update_reference(self, data: dict[str, torch.Tensor]) -> dict[str, float]:
        """The update written plainly: per-robot, per-task GAE loops, ``torch.distributions.Normal``, a loop over
        the value heads. The readable statement of what :meth:`_update_fused` computes."""
        cfg = self.cfg
        t, n = data["done"].shape
        m = self.num_tasks
        x_actor, x_critic = self._inputs(data["obs"])
        _, x_critic_next = self._inputs(data["next_obs"])
        with torch.no_grad():
            dist = torch.distributions.Normal(self._policy_mean(x_actor, data["hold"]), self.log_std.exp())
            old_logp = dist.log_prob(data["act"]).sum(-1)  # [T, N]
            v = self._values(x_critic).double()
            v_next = self._values(x_critic_next).double()
        reward, terminated, done = data["reward"].double(), data["terminated"].double(), data["done"].double()
        gae = torch.zeros(t, n, m, dtype=torch.float64)
        for i in range(n):
            for k in range(m):
                following = 0.0  # GAE_k^i of step t+1 of the same episode
                for s in reversed(range(t)):
                    bootstrap = 0.0 if terminated[s, i] else cfg.gamma * float(v_next[s, i, k])
                    delta = float(reward[s, i, k]) + bootstrap - float(v[s, i, k])
                    carry = 0.0 if done[s, i] else cfg.gamma * cfg.gae_lambda * following
                    following = delta + carry
                    gae[s, i, k] = following
        returns = (gae + v).numpy()
        if cfg.ppo_value_norm:
            self.value_norm.update(returns.reshape(-1, m))
        adv = sum(gae[:, :, k] for k in range(m)).reshape(-1)  # A^i = sum_k GAE_k^i
        adv = ((adv - adv.mean()) / (adv.std(correction=0) + 1e-8)).float()
        target = torch.from_numpy(self._targets(returns)).float().reshape(t * n, m)
        x_actor, x_critic = x_actor.reshape(t * n, -1), x_critic.reshape(t * n, -1)
        act, old_logp = data["act"].reshape(t * n, -1), old_logp.reshape(-1)
        hold = None if data["hold"] is None else data["hold"].reshape(t * n, -1)
        totals, heads = np.zeros(5), np.zeros(self.num_tasks)
        batches = self._minibatches(t * n)
        for idx in batches:
            mean = self._policy_mean(x_actor[idx], None if hold is None else hold[idx])
            dist = torch.distributions.Normal(mean, self.log_std.exp())
            ratio = (dist.log_prob(act[idx]).sum(-1) - old_logp[idx]).exp()
            surrogate = torch.minimum(ratio * adv[idx], ratio.clamp(1 - cfg.ppo_clip, 1 + cfg.ppo_clip) * adv[idx])
            policy_loss = -surrogate.mean()
            values = self.critic(x_critic[idx])
            head_losses = torch.stack([((values[:, k] - target[idx, k]) ** 2).mean() for k in range(m)])
            value_loss = head_losses.sum()
            entropy = dist.entropy()[0].sum()
            self._step(policy_loss + 0.5 * value_loss - cfg.ppo_entropy * entropy)
            with torch.no_grad():
                kl = ((ratio - 1) - ratio.log()).mean()
                clipped = ((ratio - 1).abs() > cfg.ppo_clip).float().mean()
            totals += [policy_loss.item(), value_loss.item(), entropy.item(), kl.item(), clipped.item()]
            heads += head_losses.detach().numpy()
        return self._record(totals / len(batches), heads / len(batches))

    # ---- export and state ---------------------------------------------------------------

    def export_actors(self) -> list[dict[str, torch.Tensor]]:
        """Each robot's deterministic policy (the mean) as a plain ``Actor`` state dict on raw observations."""
        out = []
        for i in range(self.num_agents):
            state = {f"layers.{2 * j}.{kind}": torch.from_numpy(
                (w[i].T if kind == "weight" else b[i, 0]).copy()) for j, (w, b) in enumerate(self._actor_np)
                for kind in ("weight", "bias")}
            if self.order is not None:
                state["input_order"] = self.order.as_tensor()
            if self.hold is not None:
                state["hold_term"] = self.hold.as_tensor()
            out.append(state)
        return out

    def _modules_state(self) -> dict:
        return {"actor": {k: v.clone() for k, v in self.actor.state_dict().items()},
                "critic": {k: v.clone() for k, v in self.critic.state_dict().items()},
                "log_std": self.log_std.detach().clone(), "opt": flat_adam_state(self.opt),
                "obs_norm": self.obs_norm.state_dict(), "actor_norm": self.actor_norm.state_dict(),
                "value_norm": self.value_norm.state_dict()}

    def _load_modules_state(self, state: dict) -> None:
        try:
            self.actor.load_state_dict(state["actor"])
            self.critic.load_state_dict(state["critic"])
        except RuntimeError as exc:
            raise ValueError(f"checkpoint does not fit this {self.name} (agents, tasks or widths): {exc}") from None
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        load_flat_adam_state(self.opt, state["opt"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self._load_actor_norm(state)
        self.value_norm.load_state_dict(state["value_norm"])
        self._fold_actors()

    def model_state(self, acting_only: bool = False) -> dict:
        """The policy with its observation normaliser and, unless ``acting_only``, the value heads with
        theirs: a finished run's published model, without the optimiser or the rollout."""
        state = {"actor": {k: v.clone() for k, v in self.actor.state_dict().items()},
                 "log_std": self.log_std.detach().clone(), "obs_norm": self.obs_norm.state_dict(),
                 "actor_norm": self.actor_norm.state_dict()}
        if not acting_only:
            state |= {"critic": {k: v.clone() for k, v in self.critic.state_dict().items()},
                      "value_norm": self.value_norm.state_dict()}
        return state

    def load_model_state(self, state: dict, actors: list[dict[str, torch.Tensor]]) -> None:
        """Inverse of :meth:`model_state`; the deployed actors are folded again from the policy."""
        try:
            self.actor.load_state_dict(state["actor"])
            if "critic" in state:
                self.critic.load_state_dict(state["critic"])
        except RuntimeError as exc:
            raise ValueError(f"the model does not fit this {self.name} (agents, tasks or widths): {exc}") from None
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self._load_actor_norm(state)
        if "value_norm" in state:
            self.value_norm.load_state_dict(state["value_norm"])
        self._fold_actors()

    def _load_actor_norm(self, state: dict) -> None:
        """The policy's normaliser; a sorting policy cannot act without it."""
        if "actor_norm" in state:
            self.actor_norm.load_state_dict(state["actor_norm"])
        elif self.order is not None:
            raise ValueError(f"the model has no policy normaliser: it was not trained by this {self.name} "
                             "with ppo_sort_inputs=true")

    def replay_state(self) -> dict:
        """The unfinished rollout, its cut marks and the stager (``replay.pt``'s content)."""
        return {**super().replay_state(), "cut": torch.from_numpy(self._cut.copy()),
                "cut_next": self._cut_next, "episode_ended": self._episode_ended}

    def load_replay_state(self, state: dict) -> None:
        super().load_replay_state(state)
        self._cut[:] = state["cut"].numpy()
        self._cut_next, self._episode_ended = bool(state["cut_next"]), bool(state["episode_ended"])
