"""EPPO-TDec: PPO whose policy and values take any number of robots and targets, and its holistic twin EPPO.

Not in the paper (issue 40). MAPPO-TDec (:mod:`~tdec_policy.core.algos.ppo`) reads a flat observation of
one team's size and keeps one value head per sub-task, so a model drives exactly the team it was trained
with. Here the networks read entities (:mod:`~tdec_policy.core.entity_nets`): the robot itself, each target
with its relation to the peers, each peer, pooled by masked attention, so one model acts in a team of any
size and is trained on a mix of them (``TrainConfig.env_mix``: each episode's team drawn from a list).

* **TDec for any M.** The value of sub-task k is one shared head evaluated per target, V(o_i, target_k):
  robot i's value of covering target k, trained on r_k^i, whatever the number of targets. The reward
  vector's first M entries are the M targets' sub-tasks in the observation's order (B's and C's); further
  sub-tasks (a world's contact penalty of its own) get a head each on the robot's context. Robot i's
  advantage is A^i = sum_k GAE_k^i, as in MAPPO-TDec. The target heads share one return normaliser (the
  targets are exchangeable), each other sub-task has its own.
* **The holistic twin** (``eppo``) has one head on the summed reward R^i, on the same context.
* **Mixed teams.** Each team size's transitions are kept apart (their observations differ in size); GAE
  runs per team, advantages are normalised per team (a team of 12 sums 12 targets' advantages), and every
  mini-batch holds each team's share of its shuffled samples, so one optimiser step sees every size.
* **Acting.** Deterministic actions (every evaluation, ``tdec eval``, the nodes) come from the fixed-order
  numpy forward, bit-identical on every CPU; exploring rollouts compute the same mean by BLAS (20-60 times
  faster here, the last bits CPU-dependent) and add the Gaussian noise. The update's log-probabilities
  are torch's, on the stored actions, as in MAPPO.
* **Deployed**: one actor for every robot (:class:`~tdec_policy.core.entity_nets.EntityActor`), exported as
  the ``actors`` of the checkpoint with its architecture and the team's layout;
  :func:`~tdec_policy.core.entity_nets.load_team_actor` rebinds it to any team.

It reads MAPPO's ``ppo_*`` fields (learning rate, rollout, epochs, mini-batches, clip, entropy, gradient
clip, the head's hidden sizes, the initial log std, value normalisation) and its own ``eppo_*`` fields.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from tdec_policy.core.algos.base import Learner, seeded_torch
from tdec_policy.core.algos.ppo import LayoutSettingError, RunningMoments
from tdec_policy.core.algos.ppo import check_config as check_ppo_config
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.entity_nets import (
    CRITIC_TARGET_RECORDS,
    POLICY_FORMS,
    RECORDS,
    EntityCritic,
    EntityInputs,
    EntityLayout,
    EntityPolicy,
    actor_config,
    entity_inputs,
    policy_arrays,
    policy_mean_numpy,
)
from tdec_policy.core.optim import flat_adam_state, load_flat_adam_state
from tdec_policy.core.replay import ReplayBuffer
from tdec_policy.core.spec import EnvSpec, task_kind

_LOG_2PI = math.log(2.0 * math.pi)
_FIELDS = ("obs", "act", "reward", "next_obs", "terminated", "cut")


def check_config(cfg: AlgoConfig) -> None:
    """Refuse settings EPPO cannot run with (a ValueError naming the field)."""
    check_ppo_config(cfg)
    if cfg.eppo_width < 1 or cfg.eppo_heads < 1 or cfg.eppo_key_dim < 1:
        raise ValueError("eppo_width, eppo_heads and eppo_key_dim must be positive")
    if cfg.eppo_policy not in POLICY_FORMS:
        raise ValueError(f"eppo_policy must be one of {POLICY_FORMS}, not {cfg.eppo_policy!r}")
    if cfg.eppo_width % cfg.eppo_heads:
        raise ValueError(f"eppo_width ({cfg.eppo_width}) must be a multiple of eppo_heads ({cfg.eppo_heads})")


class EntityPPO(Learner):
    """EPPO-TDec (``holistic=False``: a value per target and per other sub-task) or EPPO (one value on R)."""

    discrete = False
    reads: ClassVar[frozenset[str]] = frozenset({
        "gamma", "gae_lambda", "bootstrap_truncation", "ppo_lr", "ppo_rollout_steps", "ppo_epochs",
        "ppo_minibatches", "ppo_clip", "ppo_entropy", "ppo_max_grad_norm", "ppo_hidden_sizes", "ppo_log_std_init",
        "ppo_value_norm", "eppo_width", "eppo_heads", "eppo_key_dim", "eppo_own_position", "eppo_policy"})

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        if not spec.continuous:
            raise ValueError("eppo/eppo_tdec need a continuous (Box) action space")
        check_config(cfg)
        self.team: EnvSpec | None = None
        self._own_position = cfg.eppo_own_position
        self.view, self.critic_view = self._view(spec), self._view(spec, critic=True)
        self.kind = self.view.kind()
        self.others = 0 if holistic else self._other_tasks(spec, self.critic_view)
        super().__init__(spec, cfg, seed, holistic)
        heads, key = cfg.eppo_heads, cfg.eppo_key_dim
        with seeded_torch(seed):
            self.policy = EntityPolicy(self.kind, spec.act_dim, cfg.eppo_width, cfg.ppo_hidden_sizes, heads, key,
                                       cfg.eppo_policy)
            self.critic = EntityCritic(self.kind, cfg.eppo_width, cfg.ppo_hidden_sizes, heads, key,
                                       per_target=not holistic, others=1 if holistic else self.others)
            self.log_std = nn.Parameter(torch.full((spec.act_dim,), float(cfg.ppo_log_std_init)))
        self._params = [*self.policy.parameters(), self.log_std, *self.critic.parameters()]
        self.opt = torch.optim.Adam(self._params, lr=cfg.ppo_lr, eps=1e-5)
        # channel 0: every target's value (TDec) or the holistic one; then one per other sub-task
        self.value_norms = [RunningMoments(1) for _ in range(1 if holistic else 1 + self.others)]
        self._w = policy_arrays(self.policy)
        self._groups: dict[tuple[int, int], dict] = {}
        self._stored = 0
        self._cut_next = False
        self._episode_ended = False
        self._last_group: tuple[int, int] | None = None
        self._last_losses: tuple[list[float], float] = ([0.0], 0.0)
        self.bind_team(spec)

    # ---- the team ------------------------------------------------------------------------

    def _view(self, spec: EnvSpec, critic: bool = False) -> EntityLayout:
        try:
            return EntityLayout.from_layout(spec.obs_layout, self._own_position, critic=critic)
        except ValueError as exc:
            raise LayoutSettingError(f"eppo: {exc}; eppo needs a world whose observation layout names its targets "
                                     "and peers (navigation, dynamic_targets)") from None

    @staticmethod
    def _other_tasks(spec: EnvSpec, view: EntityLayout) -> int:
        """The sub-tasks after the M targets' (a world's own contact sub-task); the first M must be the targets',
        in the order the values read them: B's and C's offsets, or the obstacles world's ``target_records``."""
        m = view.targets[1]
        if view.schema == RECORDS and not any(name == CRITIC_TARGET_RECORDS for name, _ in spec.obs_layout):
            raise LayoutSettingError("eppo_tdec: the observation holds the nearest targets, in no fixed order, so no "
                                     "value can be matched with a target's sub-task; train on the world with "
                                     "train_env_kwargs '{\"critic_records\": true}' (every target's record for the "
                                     "values), or use eppo (holistic)")
        kinds = [task_kind(n) for n in spec.task_names]
        if len(kinds) < m or len(set(kinds[:m])) > 1:
            raise LayoutSettingError(f"eppo_tdec: the first {m} sub-tasks must be the {m} observed targets' (one "
                                     f"kind), got {list(spec.task_names)}; use eppo (holistic) for this world")
        return len(kinds) - m

    def bind_team(self, spec: EnvSpec) -> None:
        """Act and store for this team from now on (every runner binds its own before each episode)."""
        if spec is self.team:
            return
        view, critic_view = self._view(spec), self._view(spec, critic=True)
        if view.kind() != self.kind or critic_view.kind() != self.kind or spec.act_dim != self.spec.act_dim:
            raise ValueError(f"eppo: a team whose entities have sizes {view.kind()} cannot use a model of {self.kind}")
        self.team, self.view, self.critic_view = spec, view, critic_view
        self._learns_here: bool | None = None  # whether this team's transitions can train the values: checked once
        self.num_agents = spec.num_agents
        self.num_tasks = 1 if self.holistic else spec.num_tasks
        self.task_names = ("holistic",) if self.holistic else spec.task_names

    def _key(self) -> tuple[int, int]:
        return (self.num_agents, self.view.obs_dim)

    def _make_buffer(self, seed: int) -> ReplayBuffer:
        """Unused (transitions are kept per team in ``_groups``); the base class wants one."""
        return ReplayBuffer(1, self.spec.num_agents, self.spec.obs_dim, self.spec.num_tasks, self.spec.act_dim,
                            seed=seed)

    # ---- acting -------------------------------------------------------------------------

    @property
    def std(self) -> np.ndarray:
        return self.log_std.detach().exp().numpy()

    def _mean(self, obs: np.ndarray, fast: bool = False, rng: np.random.Generator | None = None) -> np.ndarray:
        x = entity_inputs(self.view, np.asarray(obs, np.float32).reshape(-1, self.view.obs_dim))
        return policy_mean_numpy(self._w, x, self.cfg.eppo_heads, self.cfg.eppo_key_dim, fast=fast, rng=rng)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """The deterministic action [N, A] (fixed-order forward); exploring, a sample of the policy: a Gaussian
        around the mean (of a component drawn by its weight, in the choice form); the env clips it."""
        if not explore:
            return self._mean(obs)
        mean = self._mean(obs, fast=True, rng=self.rng)
        return (mean + self.std * self.rng.standard_normal(mean.shape)).astype(np.float32)

    def bootstrap_actions(self, next_obs: np.ndarray) -> np.ndarray:
        """PPO bootstraps from V(s'), never from a next action: none is computed at a cut."""
        return np.zeros((len(next_obs), self.spec.act_dim), np.float32)

    def log_prob(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """log pi(act | obs) [N] of the current policy (float64; torch's forward, as the update computes it)."""
        x = entity_inputs(self.view, np.asarray(obs, np.float32).reshape(-1, self.view.obs_dim)).torch()
        with torch.no_grad():
            return self._log_prob_t(x, torch.as_tensor(np.asarray(act, np.float32))).double().numpy()

    # ---- data -----------------------------------------------------------------------------

    def cut_transition(self, next_obs: np.ndarray, terminated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._cut_next = True
        return super().cut_transition(next_obs, terminated)

    def add_transition(self, obs: np.ndarray, act: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
                       next_act: np.ndarray, terminated: np.ndarray) -> None:
        if self._learns_here is None:  # an evaluation-only team (no target records for the values) never stores
            if not self.holistic and self._other_tasks(self.team, self.critic_view) != self.others:
                raise ValueError(f"eppo_tdec: this team has {self._other_tasks(self.team, self.critic_view)} "
                                 f"sub-tasks besides its targets', the model {self.others}")
            self._learns_here = True
        key = self._key()
        group = self._groups.setdefault(key, {"view": self.view, "critic_view": self.critic_view,
                                              **{f: [] for f in _FIELDS}})
        for name, value in (("obs", obs), ("act", act), ("next_obs", next_obs), ("terminated", terminated)):
            group[name].append(np.asarray(value, np.float32).copy())
        group["reward"].append(np.asarray(reward, np.float64).copy())
        group["cut"].append(self._cut_next)
        self._last_group = key
        self._stored += 1
        self._episode_ended = self._cut_next or bool(np.all(terminated))
        self._cut_next = False

    def break_rollout(self) -> None:
        """The next transition does not follow the last one stored: GAE must not run across the gap."""
        if self._last_group is not None and self._groups.get(self._last_group, {}).get("cut"):
            self._groups[self._last_group]["cut"][-1] = True

    def train_step(self) -> dict[str, float]:
        """Count one env step; update once a full rollout ends an episode (or the store is full)."""
        self.collect()
        if not self.store_full() and (self._stored < self.cfg.ppo_rollout_steps or not self._episode_ended):
            return {}
        return self.update_rollout()

    def collect(self) -> None:
        self.env_steps += 1

    def store_full(self) -> bool:
        return self._stored >= 2 * self.cfg.ppo_rollout_steps

    def update_rollout(self) -> dict[str, float]:
        metrics = self.update()
        self.updates += 1
        self.last_metrics = metrics
        return metrics

    # ---- the update -------------------------------------------------------------------------

    def _channels(self, m: int) -> np.ndarray:
        """The normaliser channel of each value output of a team with m targets."""
        if self.holistic:
            return np.zeros(1, np.int64)
        return np.concatenate([np.zeros(m, np.int64), np.arange(1, 1 + self.others)])

    def _values(self, x: dict[str, torch.Tensor], channels: np.ndarray) -> torch.Tensor:
        """The critic's outputs in return units [B, C]."""
        v = self.critic(x)
        if self.cfg.ppo_value_norm:
            mean, std = self._norm_stats(channels)
            v = v * torch.as_tensor(std, dtype=torch.float32) + torch.as_tensor(mean, dtype=torch.float32)
        return v

    def _norm_stats(self, channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of each value output's return normaliser."""
        mean = np.array([self.value_norms[c].mean[0] for c in channels])
        std = np.array([self.value_norms[c].std[0] for c in channels])
        return mean, std

    def _log_prob_t(self, x: dict[str, torch.Tensor], act: torch.Tensor) -> torch.Tensor:
        return self.policy.log_prob(x, act, self.log_std)

    def _prepare(self, group: dict) -> dict:
        """One team's rollout as flat samples [T*N, ...] with advantages and value targets (returns units)."""
        cfg = self.cfg
        view: EntityLayout = group["view"]
        critic_view: EntityLayout = group["critic_view"]
        obs = np.stack(group["obs"])  # [T, N, D]
        t, n = obs.shape[:2]
        reward = np.stack(group["reward"])  # [T, N, M_env]
        if self.holistic:
            reward = reward.sum(-1, keepdims=True)
        terminated = np.stack(group["terminated"]).astype(np.float64)  # [T, N]
        done = np.maximum(terminated, np.asarray(group["cut"], np.float64)[:, None])
        done[-1] = 1.0  # the rollout's end: bootstrap from V(s'), never run into the next rollout
        channels = self._channels(critic_view.targets[1])

        def flat(inputs: EntityInputs) -> dict[str, torch.Tensor]:
            return {k: v.reshape(t * n, *v.shape[2:]) for k, v in inputs.torch().items()}

        x = flat(entity_inputs(view, obs))
        xc, xc_next = (flat(entity_inputs(critic_view, obs)),
                       flat(entity_inputs(critic_view, np.stack(group["next_obs"]))))
        act = torch.from_numpy(np.stack(group["act"]).reshape(t * n, -1))
        with torch.no_grad():
            old_logp = self._log_prob_t(x, act)
            v = self._values(xc, channels).double().numpy().reshape(t, n, -1)
            v_next = self._values(xc_next, channels).double().numpy().reshape(t, n, -1)
        not_term = 1.0 - terminated[..., None]
        keep = cfg.gamma * cfg.gae_lambda * (1.0 - done)[..., None]
        delta = reward + cfg.gamma * not_term * v_next - v
        gae = np.zeros_like(delta)
        running = np.zeros_like(delta[0])
        for step in range(t - 1, -1, -1):  # GAE per robot and sub-task at once
            running = delta[step] + keep[step] * running
            gae[step] = running
        adv = gae.sum(-1).reshape(-1)  # A^i = sum_k GAE_k^i
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)  # per team: a larger team sums more sub-tasks
        return {"x": x, "xc": xc, "act": act, "old_logp": old_logp, "adv": torch.from_numpy(adv).float(),
                "returns": (gae + v).reshape(t * n, -1), "channels": channels, "size": t * n,
                "target_mask": xc["target_mask"]}

    def update(self) -> dict[str, float]:
        """One PPO update on the stored rollouts of every team, which it then drops."""
        cfg = self.cfg
        data = [self._prepare(g) for g in self._groups.values() if g["obs"]]
        if cfg.ppo_value_norm:  # every target's returns into channel 0, each other sub-task's into its own
            for c, norm in enumerate(self.value_norms):
                rows = []
                for d in data:
                    picked = d["returns"][:, d["channels"] == c]
                    if c == 0 and not self.holistic:
                        picked = picked[d["target_mask"].numpy() > 0.5]
                    rows.append(picked.reshape(-1, 1))
                norm.update(np.concatenate(rows))
        for d in data:
            target = d["returns"]
            if cfg.ppo_value_norm:
                mean, std = self._norm_stats(d["channels"])
                target = (target - mean) / std
            d["target"] = torch.from_numpy(target).float()
        totals, heads = np.zeros(5), np.zeros(2)
        steps = 0
        for _ in range(cfg.ppo_epochs):
            chunks = [torch.from_numpy(self.rng.permutation(d["size"])).tensor_split(cfg.ppo_minibatches)
                      for d in data]
            for b in range(cfg.ppo_minibatches):
                parts = [(d, c[b]) for d, c in zip(data, chunks, strict=True) if len(c[b])]
                count = sum(len(idx) for _, idx in parts)
                if not count:
                    continue
                policy_sum = value_sum = kl_sum = clip_sum = 0.0
                target_sum = other_sum = 0.0
                for d, idx in parts:
                    x = {k: v[idx] for k, v in d["x"].items()}
                    logp = self._log_prob_t(x, d["act"][idx])
                    log_ratio = logp - d["old_logp"][idx]
                    ratio = log_ratio.exp()
                    a = d["adv"][idx]
                    policy_sum = policy_sum - torch.minimum(
                        ratio * a, ratio.clamp(1 - cfg.ppo_clip, 1 + cfg.ppo_clip) * a).sum()
                    xc = {k: v[idx] for k, v in d["xc"].items()}
                    err = (self.critic(xc) - d["target"][idx]).square()  # [B, C]
                    if not self.holistic:
                        m = xc["target_mask"].shape[1]
                        err = torch.cat([err[:, :m] * xc["target_mask"], err[:, m:]], -1)
                        target_sum += float(err[:, :m].detach().sum())
                        other_sum += float(err[:, m:].detach().sum())
                    else:
                        other_sum += float(err.detach().sum())
                    value_sum = value_sum + err.sum()
                    with torch.no_grad():
                        kl_sum += float(((ratio - 1) - log_ratio).sum())
                        clip_sum += float(((ratio - 1).abs() > cfg.ppo_clip).float().sum())
                entropy = (self.log_std + 0.5 * (1.0 + _LOG_2PI)).sum()
                policy_loss, value_loss = policy_sum / count, value_sum / count
                self._step(policy_loss + 0.5 * value_loss - cfg.ppo_entropy * entropy)
                totals += [policy_loss.item(), value_loss.item(), entropy.item(), kl_sum / count, clip_sum / count]
                heads += [target_sum / count, other_sum / count]
                steps += 1
        self._groups.clear()
        self._stored = 0
        self._episode_ended = False
        self._last_group = None
        steps = max(steps, 1)
        self._last_losses = ((heads / steps).tolist(), float(totals[0] / steps))
        return dict(zip(("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"),
                        (totals / steps).tolist(), strict=True))

    def _step(self, loss: torch.Tensor) -> None:
        self.opt.zero_grad()
        loss.backward()
        if self.cfg.ppo_max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self._params, self.cfg.ppo_max_grad_norm)
        self.opt.step()

    def loss_breakdown(self) -> dict[str, list[float]]:
        """Last update's value loss of the target heads and of the other heads (the twin's one value: the
        second), and the policy's loss, under the actor-critic learners' keys."""
        heads, policy = self._last_losses
        return {"critic_losses": heads, "actor_losses": [policy]}

    # ---- export and state ---------------------------------------------------------------

    def export_actors(self) -> list[dict[str, torch.Tensor]]:
        """One deterministic policy for every robot of the bound team (the same dict, stored once)."""
        cfg = self.cfg
        state = {"entity_actor": actor_config(self.kind, self.spec.act_dim, cfg.eppo_width, cfg.ppo_hidden_sizes,
                                              cfg.eppo_heads, cfg.eppo_key_dim, cfg.eppo_own_position,
                                              cfg.eppo_policy),
                 "entity_layout": self.view.as_tensor(),
                 **{f"policy.{k}": v.detach().clone() for k, v in self.policy.state_dict().items()}}
        return [state] * self.num_agents

    def _modules_state(self) -> dict:
        return {"policy": {k: v.clone() for k, v in self.policy.state_dict().items()},
                "critic": {k: v.clone() for k, v in self.critic.state_dict().items()},
                "log_std": self.log_std.detach().clone(), "opt": flat_adam_state(self.opt),
                "value_norm": [norm.state_dict() for norm in self.value_norms]}

    def _load_modules_state(self, state: dict) -> None:
        try:
            self.policy.load_state_dict(state["policy"])
            self.critic.load_state_dict(state["critic"])
        except RuntimeError as exc:
            raise ValueError(f"checkpoint does not fit this {self.name} (entity sizes, tasks, widths): {exc}") from None
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        load_flat_adam_state(self.opt, state["opt"])
        self._load_norms(state["value_norm"])

    def _load_norms(self, states: list[dict]) -> None:
        if len(states) != len(self.value_norms):
            raise ValueError(f"the model has {len(states)} value normalisers, this {self.name} {len(self.value_norms)}")
        for norm, st in zip(self.value_norms, states, strict=True):
            norm.load_state_dict(st)

    def model_state(self, acting_only: bool = False) -> dict:
        """The std and, unless ``acting_only``, the values with their normaliser; the policy's weights are the
        file's exported actor (stored once)."""
        state: dict = {"log_std": self.log_std.detach().clone()}
        if not acting_only:
            state |= {"critic": {k: v.clone() for k, v in self.critic.state_dict().items()},
                      "value_norm": [norm.state_dict() for norm in self.value_norms]}
        return state

    def load_model_state(self, state: dict, actors: list[dict[str, torch.Tensor]]) -> None:
        if not actors or "entity_actor" not in actors[0]:
            raise ValueError(f"the model holds no entity actor: it was not trained by {self.name}")
        policy = {k[len("policy."):]: v for k, v in actors[0].items() if k.startswith("policy.")}
        try:
            self.policy.load_state_dict(policy)
            if "critic" in state:
                self.critic.load_state_dict(state["critic"])
        except RuntimeError as exc:
            raise ValueError(f"the model does not fit this {self.name} (entity sizes, tasks, widths): {exc}") from None
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        if "value_norm" in state:
            self._load_norms(state["value_norm"])

    def replay_state(self) -> dict:
        """The unfinished rollout of every team (``replay.pt``'s content)."""
        groups = []
        for (n, d), g in self._groups.items():
            if not g["obs"]:
                continue
            groups.append({"num_agents": n, "obs_dim": d, "view": g["view"].as_tensor(),
                           "critic_view": g["critic_view"].as_tensor(),
                           **{f: torch.from_numpy(np.stack(g[f])) for f in _FIELDS if f != "cut"},
                           "cut": torch.tensor(g["cut"], dtype=torch.bool)})
        return {"groups": groups, "stager": self.stager.state_dict(), "stored": self._stored,
                "cut_next": self._cut_next, "episode_ended": self._episode_ended,
                "last_group": list(self._last_group) if self._last_group else []}

    def load_replay_state(self, state: dict) -> None:
        self._groups = {}
        for g in state["groups"]:
            key = (int(g["num_agents"]), int(g["obs_dim"]))
            self._groups[key] = {"view": EntityLayout.from_tensor(g["view"]),
                                 "critic_view": EntityLayout.from_tensor(g["critic_view"]),
                                 **{f: list(g[f].numpy().copy()) for f in _FIELDS if f != "cut"},
                                 "cut": [bool(c) for c in g["cut"].tolist()]}
        self.stager.load_state_dict(state["stager"])
        self._stored = int(state["stored"])
        self._cut_next, self._episode_ended = bool(state["cut_next"]), bool(state["episode_ended"])
        self._last_group = tuple(state["last_group"]) if state["last_group"] else None

