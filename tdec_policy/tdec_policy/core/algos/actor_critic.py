"""MADPG-TDec (Algorithm 2, eqs. 30-33) and its holistic baseline MADPG (eqs. 22-27).

Per agent i: a deterministic actor pi_i(s_i) (tanh output) and M sub-critics
Q_k^i(s_i, a_i, a_-i). The critic sees the agent's own observation and the joint action with
its own action first, then the peers' in robot order; it never sees the peers' observations.

* Critic targets (eq. 33): y_k = r_k + gamma * (1 - terminated) * Q_k^i'(s'_i, pi_i'(s'_i), a'_-i)
  with the target critic Q' and target actor pi'. The peers' next actions a'_-i follow
  ``peer_next_actions``:

  - ``"policy"`` (default, the paper): a'_j = pi_j'(s'_j), each peer's target actor on the peer's
    own next observation (the text after eq. 25: "calculated by their own actors"; MADDPG does
    the same). The replay holds the joint transition, so s'_j is at hand.
  - ``"replay"``: the actions the peers took at t+1 (with their exploration noise, by the policies
    of then), stored in the replay as ``next_act``; for the last transition of a truncated
    episode that is :meth:`~tdec_policy.core.algos.base.Learner.bootstrap_actions` at s'_T.
* Actor loss (eq. 30): -sum_k Q_k^i(s_i, pi_i(s_i), a_-i), a_-i from the batch, with the critics
  already updated in this step.
* Soft target updates with tau (one ``lerp_`` on the flat target parameters), Gaussian
  exploration whose std decays linearly from ``sigma_init`` to ``sigma_final``.

MADPG is the identical code with M = 1 trained on the holistic reward R^i = sum_k r_k^i. With
``holistic_critics`` K > 1 it has K critics that each regress R^i / K (an ablation: madpg_tdec's
critics, value scale and actor gradient, with the sub-critics' rewards replaced by equal shares).

Two implementations of the update compute the same numbers (``update_impl``):

* ``"fused"`` (default): all N*M sub-critics form ONE :class:`EnsembleMLP` (member i*M + k) and
  all N actors another, so an update is a few batched matmuls whatever N and M are; the losses
  are summed over members (each member still gets exactly its own MSE gradient). It runs
  without autograd: :func:`~tdec_policy.core.nets.backward` applies the same chain rule by hand
  into one flat gradient buffer, Adam (:class:`~tdec_policy.core.optim.FlatAdam`) and the soft
  update are a few ops on flat parameter tensors, and the critic inputs are assembled in
  preallocated buffers. That halves the update time, which bounds training throughput here.
* ``"reference"``: :meth:`ActorCritic._update_reference`, the equations written plainly, a loop
  over agents and tasks with autograd and ``torch.optim.Adam``. The tests hold the fused update
  to it over several consecutive updates (parameters, targets, optimiser state); both write the
  same checkpoint format.
"""

from __future__ import annotations

import numpy as np
import torch

from tdec_policy.core.algos.base import Learner, seeded_torch
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.nets import (
    EnsembleMLP,
    actor_forward_numpy,
    actor_state_dict,
    backward,
    forward_cached,
    load_actor_member,
    numpy_views,
)
from tdec_policy.core.optim import (
    FlatAdam,
    clip_grad_norm_,
    flat_adam_state,
    flatten_into,
    grad_views,
    load_flat_adam_state,
)
from tdec_policy.core.replay import Batch
from tdec_policy.core.spec import EnvSpec

UPDATE_IMPLS = ("fused", "reference")
PEER_NEXT_ACTIONS = ("policy", "replay")


class ActorCritic(Learner):
    """Multi-agent DPG with M sub-critics per agent (M = 1 for the holistic baseline)."""

    discrete = False
    acting_networks = ("actor",)
    reads = Learner.reads | {"gamma", "lr_actor", "lr_critic", "tau", "hidden_sizes", "sigma_init", "sigma_final",
                             "max_grad_norm", "update_impl", "peer_next_actions", "actor_preact_penalty",
                             "holistic_critics"}

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        if not spec.continuous:
            raise ValueError("madpg/madpg_tdec need a continuous (Box) action space")
        if cfg.update_impl not in UPDATE_IMPLS:
            raise ValueError(f"update_impl must be one of {UPDATE_IMPLS}, not {cfg.update_impl!r}")
        if cfg.actor_preact_penalty < 0.0:
            raise ValueError(f"actor_preact_penalty must be >= 0, not {cfg.actor_preact_penalty}")
        if cfg.peer_next_actions not in PEER_NEXT_ACTIONS:
            raise ValueError(f"peer_next_actions must be one of {PEER_NEXT_ACTIONS}, not {cfg.peer_next_actions!r}")
        if cfg.holistic_critics < 1 or (cfg.holistic_critics > 1 and not holistic):
            raise ValueError(f"holistic_critics must be >= 1 and is for madpg only, not {cfg.holistic_critics}")
        self._peers_from_policy = cfg.peer_next_actions == "policy"
        super().__init__(spec, cfg, seed, holistic)
        if holistic and cfg.holistic_critics > 1:
            self.num_tasks = cfg.holistic_critics
            self.task_names = tuple(f"holistic/{self.num_tasks}" for _ in range(self.num_tasks))
        n, m, d, a = self.num_agents, self.num_tasks, spec.obs_dim, spec.act_dim
        with seeded_torch(seed):
            self.actor = EnsembleMLP(n, d, a, cfg.hidden_sizes, tanh_output=True)
            self.critic = EnsembleMLP(n * m, d + n * a, 1, cfg.hidden_sizes)
            self.actor_target = EnsembleMLP(n, d, a, cfg.hidden_sizes, tanh_output=True).requires_grad_(False)
            self.critic_target = EnsembleMLP(n * m, d + n * a, 1, cfg.hidden_sizes).requires_grad_(False)
        online = [*self.actor.parameters(), *self.critic.parameters()]
        self._theta = flatten_into(online)
        self._theta_target = flatten_into([*self.actor_target.parameters(), *self.critic_target.parameters()])
        self._theta_target.copy_(self._theta)
        self._actor_np = numpy_views([(layer.weight, layer.bias) for layer in self.actor.layers])
        # Plain lists: indexing an nn.ModuleList costs more than the tiny ops it feeds.
        self._layers = {
            name: list(net.layers)
            for name, net in (("actor", self.actor), ("critic", self.critic),
                              ("actor_target", self.actor_target), ("critic_target", self.critic_target))
        }
        self._grad = torch.zeros_like(self._theta)
        n_actor = sum(p.numel() for p in self.actor.parameters())
        views = grad_views(self._grad, online)
        self._actor_grads, self._critic_grads = views[: 2 * len(self.actor.layers)], views[2 * len(self.actor.layers) :]
        self._actor_slice, self._critic_slice = slice(0, n_actor), slice(n_actor, None)
        self.actor_opt: FlatAdam | torch.optim.Adam
        self.critic_opt: FlatAdam | torch.optim.Adam
        if cfg.update_impl == "fused":
            self.actor_opt = FlatAdam(self._theta[self._actor_slice], cfg.lr_actor)
            self.critic_opt = FlatAdam(self._theta[self._critic_slice], cfg.lr_critic)
        else:
            self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor)
            self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic)
        # Column indices, in the flattened joint action [N*A], of agent i's peers in robot order:
        # the critic input of agent i is [s_i, a_i, a_peers].
        peers = [[j * a + c for j in range(n) if j != i for c in range(a)] for i in range(n)]
        self._peer_cols = torch.tensor(peers, dtype=torch.long).reshape(-1)
        self._own_cols = slice(d, d + a)
        b = cfg.batch_size
        self._x = torch.zeros(n, m, b, d + n * a)  # critic input, online and actor passes
        self._x_next = torch.zeros_like(self._x)  # critic input of the target pass
        self._dq_actor = torch.full((n * m, b, 1), -1.0 / b)  # d(-mean_b sum_k Q)/dQ
        self._last_losses = (torch.zeros(n, m), torch.zeros(n))

    def sample(self) -> Batch:
        """The base's batch; with K holistic critics every one regresses an equal share R / K."""
        batch = super().sample()
        if self.holistic and self.num_tasks > 1:
            batch.reward = batch.reward.div(self.num_tasks).expand(-1, -1, self.num_tasks)
        return batch

    # ---- acting -------------------------------------------------------------------------

    @property
    def sigma(self) -> float:
        return self._decayed(self.cfg.sigma_init, self.cfg.sigma_final)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Actor outputs in [-1, 1] (plus clipped Gaussian noise when exploring), shape [N, A].

        One observation per agent is far too small for torch's per-op overhead, so acting runs
        in numpy on zero-copy views of the actor weights (they alias the flat parameters and
        so always hold the current values).
        """
        a = actor_forward_numpy(self._actor_np, np.asarray(obs, np.float32)[:, None, :])[:, 0]
        if explore:
            a = np.clip(a + self.rng.normal(0.0, self.sigma, size=a.shape), -1.0, 1.0).astype(np.float32)
        return a

    # ---- update -------------------------------------------------------------------------

    def _fill_input(self, x: torch.Tensor, obs_e: torch.Tensor, own: torch.Tensor, acts: torch.Tensor) -> None:
        """Write [s_i, own_i, peers' actions] for every agent i into ``x`` [N, M, B, F]."""
        n, d = self.num_agents, self.spec.obs_dim
        b = obs_e.shape[1]
        x[:, :, :, :d].copy_(obs_e.unsqueeze(1))
        x[:, :, :, self._own_cols].copy_(own.unsqueeze(1))
        peers = acts.reshape(b, -1).index_select(1, self._peer_cols).view(b, n, -1).transpose(0, 1)
        x[:, :, :, d + self.spec.act_dim :].copy_(peers.unsqueeze(1))

    def update(self) -> dict[str, float]:
        """One update of Algorithm 2 (lines 9-13) by the code ``update_impl`` names."""
        return self._update_fused() if self.cfg.update_impl == "fused" else self._update_reference()

    @torch.no_grad()
    def _update_fused(self) -> dict[str, float]:
        n, m, cfg = self.num_agents, self.num_tasks, self.cfg
        batch = self.sample()
        b = batch.obs.shape[0]
        if b != self._x.shape[2]:
            raise ValueError(f"batch size changed from {self._x.shape[2]} to {b}")
        obs_e = batch.obs.transpose(0, 1)  # [N, B, D]
        next_obs_e = batch.next_obs.transpose(0, 1)
        reward = batch.reward.permute(1, 2, 0)  # [N, M, B]
        not_done = (1.0 - batch.terminated).t().unsqueeze(1)  # [N, 1, B]
        x, x_next = self._x, self._x_next
        nm = n * m

        # Targets (eq. 33): y_k = r_k + gamma * (1 - terminated) * Q_k^i'(s'_i, pi_i'(s'_i), a'_peers),
        # the peers' next actions from their target actors (next_pi [N, B, A]) or from the replay.
        next_pi = torch.tanh(forward_cached(self._layers["actor_target"], next_obs_e, []))
        next_peers = next_pi.transpose(0, 1) if self._peers_from_policy else batch.next_act
        self._fill_input(x_next, next_obs_e, next_pi, next_peers)
        q_next = forward_cached(self._layers["critic_target"], x_next.view(nm, b, -1), []).view(n, m, b)
        y = reward.addcmul(not_done, q_next, value=cfg.gamma)

        # Critics (eq. 32): each sub-critic regresses its own target, mean over the batch.
        self._fill_input(x, obs_e, batch.act.transpose(0, 1), batch.act)
        xc = x.view(nm, b, -1)
        acts: list[torch.Tensor] = []
        td = forward_cached(self._layers["critic"], xc, acts).view(n, m, b).sub_(y)
        critic_loss = td.square().mean(-1)  # [N, M]
        backward(self._layers["critic"], xc, acts, td.view(nm, b, 1).mul(2.0 / b), self._critic_grads)
        clip_grad_norm_(self._grad[self._critic_slice], cfg.max_grad_norm)
        self.critic_opt.step(self._grad[self._critic_slice])

        # Actors (eq. 30): ascend sum_k Q_k^i(s_i, pi_i(s_i), a_peers) with the updated critics.
        actor_acts: list[torch.Tensor] = []
        pre = forward_cached(self._layers["actor"], obs_e, actor_acts)  # [N, B, A] before tanh
        pi = torch.tanh(pre)
        x[:, :, :, self._own_cols].copy_(pi.unsqueeze(1))
        acts = []
        q_pi = forward_cached(self._layers["critic"], xc, acts).view(n, m, b)
        actor_loss = q_pi.sum(1).mean(-1).neg_()  # [N]
        d_own = backward(self._layers["critic"], xc, acts, self._dq_actor, input_cols=self._own_cols)
        d_pi = d_own.view(n, m, b, -1).sum(1)  # type: ignore[union-attr]
        d_pre = d_pi.mul_(1.0 - pi.square())  # tanh'
        if cfg.actor_preact_penalty > 0.0:  # + c * mean over batch and action dims of pre^2
            d_pre.add_(pre, alpha=2.0 * cfg.actor_preact_penalty / (b * pre.shape[-1]))
            actor_loss.add_(pre.square().mean((1, 2)), alpha=cfg.actor_preact_penalty)
        backward(self._layers["actor"], obs_e, actor_acts, d_pre, self._actor_grads)
        clip_grad_norm_(self._grad[self._actor_slice], cfg.max_grad_norm)
        self.actor_opt.step(self._grad[self._actor_slice])

        self._theta_target.lerp_(self._theta, cfg.tau)
        self._last_losses = (critic_loss, actor_loss)
        return {"critic_loss": float(critic_loss.sum()), "actor_loss": float(actor_loss.sum())}

    def _update_reference(self) -> dict[str, float]:
        """Eqs. 30-33 written plainly: loops over agents i and tasks k, autograd, ``torch.optim.Adam``.

        The readable statement of what :meth:`_update_fused` computes (the tests hold the two to
        the same numbers over several updates); several times slower.
        """
        n, m, cfg = self.num_agents, self.num_tasks, self.cfg
        batch = self.sample()
        obs, act, next_obs = batch.obs, batch.act, batch.next_obs  # [B, N, .]
        with torch.no_grad():
            # pi_j'(s'_j), every agent's target actor on its own next observation: agent i's own next
            # action, and (peer_next_actions="policy") the peers' next actions a'_-i of eq. 33.
            next_pi = torch.stack([member_forward(self.actor_target, j, next_obs[:, j]) for j in range(n)], 1)
            next_peers = next_pi if cfg.peer_next_actions == "policy" else batch.next_act

        # Critics (eqs. 32-33): y_k = r_k + gamma * (1 - terminated) * Q_k^i'(s'_i, pi_i'(s'_i), a'_-i)
        # with the target critics.
        critic_losses = []
        for i in range(n):
            with torch.no_grad():
                x_next = critic_input(i, next_obs[:, i], next_pi[:, i], next_peers)
            x = critic_input(i, obs[:, i], act[:, i], act)
            for k in range(m):
                e = i * m + k  # the critic ensemble's member holding Q_k^i
                with torch.no_grad():
                    q_next = member_forward(self.critic_target, e, x_next)[:, 0]
                    y = batch.reward[:, i, k] + cfg.gamma * (1.0 - batch.terminated[:, i]) * q_next
                q = member_forward(self.critic, e, x)[:, 0]
                critic_losses.append((q - y).square().mean())
        critic_loss = torch.stack(critic_losses).view(n, m)
        self.critic_opt.zero_grad()
        critic_loss.sum().backward()
        clip_grad_norm_([p.grad for p in self.critic.parameters()], cfg.max_grad_norm)
        self.critic_opt.step()

        # Actors (eqs. 30-31): ascend sum_k Q_k^i(s_i, pi_i(s_i), a_-i), the critics just updated,
        # a_-i from the batch; only the actors' parameters take this gradient. Optionally minus
        # c * mean(pre-activation^2), which keeps tanh out of saturation (actor_preact_penalty).
        actor_losses = []
        for i in range(n):
            pre = member_forward(self.actor, i, obs[:, i], squash=False)
            x = critic_input(i, obs[:, i], torch.tanh(pre), act)
            q_sum = sum(member_forward(self.critic, i * m + k, x)[:, 0] for k in range(m))
            actor_losses.append(-q_sum.mean() + cfg.actor_preact_penalty * pre.square().mean())  # type: ignore[union-attr]
        actor_loss = torch.stack(actor_losses)
        self.actor_opt.zero_grad()
        actor_loss.sum().backward(inputs=list(self.actor.parameters()))
        clip_grad_norm_([p.grad for p in self.actor.parameters()], cfg.max_grad_norm)
        self.actor_opt.step()

        # Soft target updates: theta' <- (1 - tau) * theta' + tau * theta.
        with torch.no_grad():
            for target, online in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
                for p_target, p in zip(target.parameters(), online.parameters(), strict=True):
                    p_target.mul_(1.0 - cfg.tau).add_(p, alpha=cfg.tau)
        critic_loss, actor_loss = critic_loss.detach(), actor_loss.detach()
        self._last_losses = (critic_loss, actor_loss)
        return {"critic_loss": float(critic_loss.sum()), "actor_loss": float(actor_loss.sum())}

    def loss_breakdown(self) -> dict[str, list[float]]:
        """Last update's critic loss per task (mean over agents) and actor loss per agent."""
        critic, actor = self._last_losses
        return {"critic_losses": critic.mean(0).tolist(), "actor_losses": actor.tolist()}

    # ---- export and state ---------------------------------------------------------------

    def export_actors(self) -> list[dict[str, torch.Tensor]]:
        return [actor_state_dict(self.actor, i) for i in range(self.num_agents)]

    def model_state(self, acting_only: bool = False) -> dict:
        """The critics (none with ``acting_only``): the actors are in the file once, as :meth:`export_actors`."""
        return {"networks": {} if acting_only else {"critic": self._theta[self._critic_slice].clone()}}

    def load_model_state(self, state: dict, actors: list[dict[str, torch.Tensor]]) -> None:
        if len(actors) != self.num_agents:
            raise ValueError(f"the model has {len(actors)} actors, this {self.name} {self.num_agents} robots")
        for i, actor in enumerate(actors):
            load_actor_member(self.actor, i, actor)
        super().load_model_state(state, actors)

    def _network_slices(self) -> dict[str, slice]:
        return {"actor": self._actor_slice, "critic": self._critic_slice}

    def _modules_state(self) -> dict:
        return {
            "theta": self._theta.clone(),
            "theta_target": self._theta_target.clone(),
            "actor_opt": flat_adam_state(self.actor_opt),
            "critic_opt": flat_adam_state(self.critic_opt),
        }

    def _load_modules_state(self, state: dict) -> None:
        if state["theta"].shape != self._theta.shape:
            raise ValueError(
                f"checkpoint has {state['theta'].numel()} parameters, this {self.name} has {self._theta.numel()}"
                " (different agent count, tasks or hidden sizes?)"
            )
        self._theta.copy_(state["theta"])
        self._theta_target.copy_(state["theta_target"])
        load_flat_adam_state(self.actor_opt, state["actor_opt"])
        load_flat_adam_state(self.critic_opt, state["critic_opt"])


def member_forward(net: EnsembleMLP, member: int, x: torch.Tensor, squash: bool = True) -> torch.Tensor:
    """Member ``member`` of an ensemble as the plain MLP it stands for, on inputs [B, in] (autograd);
    ``squash=False`` returns a tanh-output network's pre-activation."""
    h = x
    last = len(net.layers) - 1
    for j, layer in enumerate(net.layers):
        h = h @ layer.weight[member] + layer.bias[member, 0]
        if j < last:
            h = torch.relu(h)
    return torch.tanh(h) if net.tanh_output and squash else h


def critic_input(i: int, obs_i: torch.Tensor, own: torch.Tensor, acts: torch.Tensor) -> torch.Tensor:
    """Agent i's critic input [B, D + N*A]: [s_i, a_i, the peers' actions in robot order]; acts [B, N, A]."""
    peers = [acts[:, j] for j in range(acts.shape[1]) if j != i]
    return torch.cat([obs_i, own, *peers], -1)
