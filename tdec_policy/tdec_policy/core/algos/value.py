"""Value-based learners: MAQ(-TDec) (Algorithm 1, eqs. 9-20), VDN(-TDec) and QMIX(-TDec).

All share :class:`ValueLearner` (DQN-style: replay, epsilon-greedy on the sum of sub-Qs,
target network hard-copied every ``target_update_interval`` updates, Adam, MSE loss). Each
agent i has M sub-Q networks Q_k^i (M = 1 and the summed reward for the holistic variants);
the N*M networks are ONE :class:`~tdec_policy.core.nets.EnsembleMLP`, member i*M + k, input s_i.

MAQ / MAQ-TDec (joint-action Q, Section IV-B)
    Q_k^i(s_i, .) has one output per JOINT action (|A|^N). Agent i acts epsilon-greedily on
    argmax_joint sum_k Q_k^i(s_i, joint) and executes its own component of that joint argmax.
    Targets (eq. 20) take a separate max per task: y_k = r_k^i + gamma * max_joint Q_k^i'(s'_i, .);
    loss eq. 19 on the joint action actually taken. The exact tabular form (eqs. 9, 12) is
    :class:`TabularMAQ`.

VDN / VDN-TDec (agent-wise factorisation, Sunehag et al.)
    Q_k^i(s_i, a_i) over the agent's own actions. Q_tot,k = sum_i Q_k^i(s_i, a_i) regresses the
    team task reward R_k = sum_i r_k^i with y_k = R_k + gamma * sum_i max_a Q_k^i'(s'_i, a),
    i.e. again a separate max per task, as eq. 20 does. Agents act greedily on sum_k Q_k^i.

QMIX / QMIX-TDec (monotonic mixing, Rashid et al.)
    As VDN, but Q_tot,k = Mixer_k([Q_k^i(s_i, a_i)]_i, s) with ONE mixer per task (an ensemble
    of M hypernetwork mixers, E = M), s = the concatenated observations (the scenarios have no
    separate global state). y_k = R_k + gamma * Mixer_k'([max_a Q_k^i'(s'_i, a)]_i, s').

Continuous worlds are discretised by :class:`~tdec_policy.core.spec.ActionAdapter` ({-1,0,1}^2).
An episode counts as terminated for the team when any agent terminated.

``team_reward`` (MAQ only) trains every agent's sub-Qs on the team task reward sum_j r_k^j, the
shared cooperative reward of Remark 1: all agents then learn the same joint-action function and
their independent joint argmaxes agree. With each agent's own r_k^i (the default, eq. 12 read
literally) an agent's argmax assumes peers act for ITS reward, which they do not, and greedy
execution can deadlock (two agents both "expecting" the other to give way).
"""

from __future__ import annotations

import copy
from abc import abstractmethod

import numpy as np
import torch
from torch import nn

from tdec_policy.core.algos.base import Learner, seeded_torch
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.nets import EnsembleLinear, EnsembleMLP, mlp_forward_numpy, numpy_views
from tdec_policy.core.optim import FlatAdam, clip_grad_norm_, flatten_into
from tdec_policy.core.replay import Batch, ReplayBuffer
from tdec_policy.core.spec import ActionAdapter, EnvSpec


class ValueLearner(Learner):
    """DQN-style base: Q ensemble (+ optional mixer), target copies, epsilon-greedy acting."""

    discrete = True
    acting_networks = ("q",)
    reads = Learner.reads | {"gamma", "lr", "hidden_sizes", "epsilon_init", "epsilon_final",
                             "target_update_interval", "max_grad_norm", "clip_targets"}

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        super().__init__(spec, cfg, seed, holistic)
        self.num_actions = ActionAdapter(spec, discrete_learner=True).num_actions
        with seeded_torch(seed):
            self.online = nn.ModuleDict(self._build_networks())
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self._theta = flatten_into(self.online.parameters())
        self._theta_target = flatten_into(self.target.parameters())
        # Zero-copy views of the (now flat) acting Q weights; in-place updates show in them.
        self._q_numpy = numpy_views([(layer.weight, layer.bias) for layer in self.online["q"].layers])
        self._grad = torch.zeros_like(self._theta)
        # One Adam per network (a slice of the flat tensor): a network that a loss does not touch
        # (the frozen teachers while distilling) is not moved by stale moments.
        self._groups: list[tuple[str, list[nn.Parameter], slice]] = []
        self.opts: dict[str, FlatAdam] = {}
        self._last_task_losses = torch.zeros(self.num_tasks)
        self._reward_range = [0.0, 0.0]  # the smallest and largest reward a TD target has used so far
        self._value_ratio = 0.0
        offset = 0
        for name, module in self.online.items():
            params = list(module.parameters())
            size = sum(p.numel() for p in params)
            sl = slice(offset, offset + size)
            self._groups.append((name, params, sl))
            self.opts[name] = FlatAdam(self._theta[sl], cfg.lr)
            offset += size

    @abstractmethod
    def _build_networks(self) -> dict[str, nn.Module]:
        """The online networks; key "q" is the sub-Q ensemble used for acting."""

    @abstractmethod
    def _loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(scalar loss to minimise, per-task loss [M] for logging); calls :meth:`_watch_targets`."""

    def _watch_targets(self, reward: torch.Tensor, target: torch.Tensor) -> None:
        """Measure (and with ``clip_targets`` enforce) the range of returns the rewards seen so far allow.

        Every discounted return lies in [min(r_min, 0), max(r_max, 0)] / (1 - gamma). A target
        beyond that range (``value_ratio`` > 1: its largest |target| over the widest bound) is the
        bootstrapped values running away: the TD loss diverges later (measured on simulation A,
        docs/experiments/sim_a_maq.md) but this shows it first. ``clip_targets`` projects ``target``
        in place onto the range; the exact fixed point already lies inside, so it is unchanged.
        """
        lo, hi = self._reward_range
        self._reward_range = [min(lo, float(reward.min())), max(hi, float(reward.max()))]
        if self.cfg.gamma >= 1.0:
            self._value_ratio = 0.0
            return
        low, high = (r / (1.0 - self.cfg.gamma) for r in self._reward_range)
        bound = max(-low, high)
        self._value_ratio = float(target.abs().max()) / bound if bound > 0.0 else 0.0
        if self.cfg.clip_targets:
            target.clamp_(low, high)

    # ---- acting -------------------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        return self._decayed(self.cfg.epsilon_init, self.cfg.epsilon_final)

    def sub_q(self, net: nn.Module, obs: torch.Tensor) -> torch.Tensor:
        """Sub-Q values [N, M, B, outputs] for observations [N, B, D]."""
        n, m = self.num_agents, self.num_tasks
        b = obs.shape[1]
        x = obs.unsqueeze(1).expand(n, m, b, obs.shape[-1]).reshape(n * m, b, -1)
        return net(x).view(n, m, b, -1)

    @abstractmethod
    def _greedy(self, q_sum: torch.Tensor) -> np.ndarray:
        """Own greedy action [N] from the task-summed Q values [N, outputs] at one state."""

    def _epsilon_greedy(self, q: torch.Tensor, explore: bool) -> np.ndarray:
        """Greedy own actions [N] on ``q``; when exploring, each agent acts at random with prob. epsilon."""
        actions = self._greedy(q)
        if explore:
            rand = self.rng.random(self.num_agents) < self.epsilon
            if rand.any():
                actions = actions.copy()
                actions[rand] = self.rng.integers(0, self.num_actions, size=int(rand.sum()))
        return actions

    def sub_q_numpy(self, obs: np.ndarray) -> np.ndarray:
        """Every agent's sub-Q values [N, M, outputs] at one observation each ([N, obs]), as
        :meth:`sub_q` computes them but through :func:`mlp_forward_numpy`: acting gives the
        same actions on any CPU, and one state is far too small for torch's per-op dispatch."""
        x = np.repeat(np.asarray(obs, np.float32), self.num_tasks, axis=0)[:, None, :]  # member n*M + m
        return mlp_forward_numpy(self._q_numpy, x)[:, 0].reshape(self.num_agents, self.num_tasks, -1)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """Epsilon-greedy (or greedy) own-action indices [N] on sum_k Q_k^i."""
        q = self.sub_q_numpy(obs)
        q_sum = q[:, 0]
        for k in range(1, self.num_tasks):  # in task order, as the training loss sums them
            q_sum = q_sum + q[:, k]
        return self._epsilon_greedy(torch.from_numpy(q_sum), explore)

    # ---- update -------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        loss, per_task = self._loss(self.sample())
        for _, params, _ in self._groups:
            for p in params:
                p.grad = None
        loss.backward()
        for name, params, sl in self._groups:
            if params[0].grad is None:
                continue
            grad = self._grad[sl]
            torch.cat([p.grad.reshape(-1) for p in params], out=grad)  # type: ignore[union-attr]
            clip_grad_norm_(grad, self.cfg.max_grad_norm)
            self.opts[name].step(grad)
        if (self.updates + 1) % max(self.cfg.target_update_interval, 1) == 0:
            with torch.no_grad():
                self._theta_target.copy_(self._theta)
        self._last_task_losses = per_task.detach()
        return {"loss": float(loss.detach()), "value_ratio": self._value_ratio}

    def loss_breakdown(self) -> dict[str, list[float]]:
        """Last update's loss per task."""
        return {"task_losses": self._last_task_losses.tolist()}

    # ---- state --------------------------------------------------------------------------

    def _network_slices(self) -> dict[str, slice]:
        return {name: sl for name, _, sl in self._groups}

    def _modules_state(self) -> dict:
        return {
            "theta": self._theta.clone(),
            "theta_target": self._theta_target.clone(),
            "opts": {name: opt.state_dict() for name, opt in self.opts.items()},
            "reward_range": list(self._reward_range),
        }

    def _load_modules_state(self, state: dict) -> None:
        if state["theta"].shape != self._theta.shape:
            raise ValueError(
                f"checkpoint has {state['theta'].numel()} parameters, this {self.name} has {self._theta.numel()}"
            )
        with torch.no_grad():
            self._theta.copy_(state["theta"])
            self._theta_target.copy_(state["theta_target"])
        self._reward_range = [float(x) for x in state.get("reward_range", (0.0, 0.0))]
        for name, opt in self.opts.items():
            opt.load_state_dict(state["opts"][name])


def _team_not_done(batch: Batch) -> torch.Tensor:
    """[1, B]: 0 where any agent's episode terminated (no bootstrap for the team)."""
    return (1.0 - batch.terminated.amax(1)).unsqueeze(0)


class JointActionQ(ValueLearner):
    """MAQ / MAQ-TDec with MLP sub-Q functions over joint actions (Algorithm 1)."""

    reads = ValueLearner.reads | {"team_reward", "tabular"}

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        a = ActionAdapter(spec, discrete_learner=True).num_actions
        self.num_joint = a**spec.num_agents
        if self.num_joint > 100_000:
            raise ValueError(f"{a}^{spec.num_agents} joint actions are too many for joint-action MAQ")
        # place[i] = |A|^(N-1-i): agent 0 is the most significant digit of a joint index.
        self._place = torch.tensor([a ** (spec.num_agents - 1 - i) for i in range(spec.num_agents)])
        super().__init__(spec, cfg, seed, holistic)

    def _build_networks(self) -> dict[str, nn.Module]:
        e = self.num_agents * self.num_tasks
        return {"q": EnsembleMLP(e, self.spec.obs_dim, self.num_joint, self.cfg.hidden_sizes)}

    def _greedy(self, q_sum: torch.Tensor) -> np.ndarray:
        joint = q_sum.argmax(-1)  # [N]: each agent's own joint argmax
        own = (joint // self._place) % self.num_actions  # agent i's digit of its own argmax
        return own.numpy()

    def _loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        n, m = self.num_agents, self.num_tasks
        b = batch.obs.shape[0]
        joint = (batch.act * self._place).sum(-1)  # [B] joint action taken
        q = self.sub_q(self.online["q"], batch.obs.transpose(0, 1))  # [N, M, B, J]
        idx = joint.view(1, 1, b, 1).expand(n, m, b, 1)
        q_taken = q.gather(-1, idx).squeeze(-1)
        with torch.no_grad():
            q_next = self.sub_q(self.target["q"], batch.next_obs.transpose(0, 1)).amax(-1)  # eq. 20
            not_done = (1.0 - batch.terminated).t().unsqueeze(1)  # [N, 1, B]
            reward = batch.reward.permute(1, 2, 0)  # [N, M, B]
            if self.cfg.team_reward:
                reward = reward.sum(0, keepdim=True).expand_as(reward)
            y = reward + self.cfg.gamma * not_done * q_next
            self._watch_targets(reward, y)
        per_member = (q_taken - y).square().mean(-1)  # [N, M], eq. 19
        return per_member.sum(), per_member.mean(0)


class AgentwiseQ(ValueLearner):
    """VDN and QMIX (and their TDec forms): per-agent utilities over own actions, mixed per task."""

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool, mixer: bool) -> None:
        self.use_mixer = mixer
        super().__init__(spec, cfg, seed, holistic)

    def _build_networks(self) -> dict[str, nn.Module]:
        e = self.num_agents * self.num_tasks
        nets: dict[str, nn.Module] = {
            "q": EnsembleMLP(e, self.spec.obs_dim, self.num_actions, self.cfg.hidden_sizes)
        }
        if self.use_mixer:
            state_dim = self.num_agents * self.spec.obs_dim
            nets["mixer"] = QMixer(self.num_tasks, self.num_agents, state_dim, self.cfg.mixer_embed)
        return nets

    def _greedy(self, q_sum: torch.Tensor) -> np.ndarray:
        return q_sum.argmax(-1).numpy()

    def _mix(self, nets: nn.ModuleDict, q: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Q_tot per task [M, B] from agent utilities q [N, M, B] and observations [B, N, D]."""
        if not self.use_mixer:
            return q.sum(0)
        state = obs.reshape(obs.shape[0], -1)
        return nets["mixer"](q.permute(1, 2, 0), state)

    def _loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        n, m = self.num_agents, self.num_tasks
        b = batch.obs.shape[0]
        q = self.sub_q(self.online["q"], batch.obs.transpose(0, 1))  # [N, M, B, A]
        idx = batch.act.t().reshape(n, 1, b, 1).expand(n, m, b, 1)
        q_tot = self._mix(self.online, q.gather(-1, idx).squeeze(-1), batch.obs)  # [M, B]
        with torch.no_grad():
            q_next = self.sub_q(self.target["q"], batch.next_obs.transpose(0, 1)).amax(-1)  # [N, M, B]
            q_tot_next = self._mix(self.target, q_next, batch.next_obs)
            team_reward = batch.reward.sum(1).t()  # [M, B]: R_k = sum_i r_k^i
            y = team_reward + self.cfg.gamma * _team_not_done(batch) * q_tot_next
            self._watch_targets(team_reward, y)
        per_task = (q_tot - y).square().mean(-1)  # [M]
        return per_task.sum(), per_task


class QMixer(nn.Module):
    """E = M independent QMIX mixers (hypernetworks on the state), evaluated as one ensemble."""

    def __init__(self, num_mixers: int, num_agents: int, state_dim: int, embed: int) -> None:
        super().__init__()
        self.num_agents = num_agents
        self.embed = embed
        self.hyper_w1 = EnsembleLinear(num_mixers, state_dim, num_agents * embed)
        self.hyper_b1 = EnsembleLinear(num_mixers, state_dim, embed)
        self.hyper_w2 = EnsembleLinear(num_mixers, state_dim, embed)
        self.value = EnsembleMLP(num_mixers, state_dim, 1, (embed,))

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Monotonic mix of agent values q [M, B, N] given state [B, S] -> Q_tot [M, B]."""
        m, b, n = q.shape
        s = state.unsqueeze(0).expand(m, b, state.shape[-1])
        w1 = self.hyper_w1(s).abs().view(m, b, n, self.embed)
        b1 = self.hyper_b1(s)
        hidden = torch.nn.functional.elu(torch.einsum("mbn,mbne->mbe", q, w1) + b1)
        w2 = self.hyper_w2(s).abs()
        return (hidden * w2).sum(-1) + self.value(s).squeeze(-1)


class TabularMAQ(Learner):
    """Exact tabular MAQ / MAQ-TDec (eqs. 9 and 12) over ``state_index(agent)``.

    The table Q[i, k, state, joint] grows as new states are met. Each observed transition is
    applied at once with step size ``tabular_lr``:
    Q_k^i(s, a) += alpha * (r_k^i + gamma * max_joint Q_k^i(s', .) - Q_k^i(s, a)).
    Acting is as in :class:`JointActionQ`: epsilon-greedy on the task-summed joint argmax.
    """

    uses_state_index = True
    reads = frozenset({"gamma", "epsilon_init", "epsilon_final", "explore_decay_fraction", "team_reward", "tabular",
                       "tabular_lr", "tabular_init", "bootstrap_truncation"})

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int, holistic: bool) -> None:
        if not spec.tabular:
            raise ValueError("tabular MAQ needs an env with state_index(agent) (e.g. treasure_hunt)")
        super().__init__(spec, cfg, seed, holistic)
        self.num_actions = ActionAdapter(spec, discrete_learner=True).num_actions
        self.num_joint = self.num_actions**self.num_agents
        self._place = np.array([self.num_actions ** (self.num_agents - 1 - i) for i in range(self.num_agents)])
        self.table = np.full((self.num_agents, self.num_tasks, 64, self.num_joint), cfg.tabular_init)
        self.rows: dict[int, int] = {}
        self._queue: list[tuple[np.ndarray, ...]] = []
        self._last_task_losses = np.zeros(self.num_tasks)

    def _make_buffer(self, seed: int) -> ReplayBuffer:
        """The table learns online and keeps no replay; a one-slot buffer keeps the interface."""
        return ReplayBuffer(1, self.num_agents, 1, self.spec.num_tasks, None, seed=seed)

    def _row(self, state: float) -> int:
        key = int(state)
        row = self.rows.get(key)
        if row is None:
            row = len(self.rows)
            if row == self.table.shape[2]:
                grown = np.full((*self.table.shape[:2], 2 * row, self.num_joint), self.cfg.tabular_init)
                grown[:, :, :row] = self.table
                self.table = grown
            self.rows[key] = row
        return row

    @property
    def epsilon(self) -> float:
        return self._decayed(self.cfg.epsilon_init, self.cfg.epsilon_final)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        rows = [self._row(s) for s in obs[:, 0]]
        q_sum = self.table[np.arange(self.num_agents), :, rows].sum(1)  # [N, J]
        joint = q_sum.argmax(-1)
        actions = (joint // self._place) % self.num_actions
        if explore:
            rand = self.rng.random(self.num_agents) < self.epsilon
            actions[rand] = self.rng.integers(0, self.num_actions, size=int(rand.sum()))
        return actions

    def add_transition(self, obs, act, reward, next_obs, next_act, terminated) -> None:
        reward = np.asarray(reward, np.float64)
        self._queue.append((obs.copy(), act.copy(), reward.copy(), next_obs.copy(), np.asarray(terminated).copy()))

    def train_step(self) -> dict[str, float]:
        """Apply eq. 12 (or 9) to every transition completed since the last step."""
        self.env_steps += 1
        if not self._queue:
            return {}
        metrics = self.update()
        self.updates += 1
        self.last_metrics = metrics
        return metrics

    def update(self) -> dict[str, float]:
        td_sq = np.zeros(self.num_tasks)
        agents = np.arange(self.num_agents)
        for obs, act, reward, next_obs, terminated in self._queue:
            r = reward.sum(-1, keepdims=True) if self.holistic else reward  # [N, M]
            if self.cfg.team_reward:
                r = np.broadcast_to(r.sum(0), r.shape)
            rows = [self._row(s) for s in obs[:, 0]]
            next_rows = [self._row(s) for s in next_obs[:, 0]]
            joint = int((act.astype(np.int64) * self._place).sum())
            q_next = self.table[agents, :, next_rows].max(-1)  # [N, M]: separate max per task
            y = r + self.cfg.gamma * (1.0 - terminated)[:, None] * q_next
            q = self.table[agents, :, rows, joint]  # [N, M]
            td = y - q
            self.table[agents, :, rows, joint] = q + self.cfg.tabular_lr * td
            td_sq += np.square(td).mean(0)
        self._last_task_losses = td_sq / len(self._queue)
        self._queue.clear()
        return {"loss": float(self._last_task_losses.sum())}

    def loss_breakdown(self) -> dict[str, list[float]]:
        """Mean squared TD error per task of the last table update."""
        return {"task_losses": self._last_task_losses.tolist()}

    def q_values(self, state_indices: np.ndarray) -> np.ndarray:
        """Sub-Q tables [N, M, J] at the given per-agent state indices (for analysis and tests)."""
        rows = [self._row(s) for s in state_indices]
        return self.table[np.arange(self.num_agents), :, rows].copy()

    def _modules_state(self) -> dict:
        n = len(self.rows)
        keys = sorted(self.rows, key=self.rows.__getitem__)
        return {"table": torch.from_numpy(self.table[:, :, :n].copy()), "keys": keys}

    def model_state(self, acting_only: bool = False) -> dict:
        return self._modules_state()  # the table is the policy, and it has no optimiser or target copy

    def load_model_state(self, state: dict, actors: list[dict[str, torch.Tensor]]) -> None:
        self._load_modules_state(state)

    def _load_modules_state(self, state: dict) -> None:
        table = state["table"].numpy()
        if table.shape[:2] != self.table.shape[:2] or table.shape[3] != self.num_joint:
            raise ValueError(f"Q-table shape {table.shape} does not fit this learner")
        self.rows = {int(k): i for i, k in enumerate(state["keys"])}
        self.table = np.full((*table.shape[:2], max(64, 2 * len(self.rows)), self.num_joint), self.cfg.tabular_init)
        self.table[:, :, : len(self.rows)] = table
