"""Entity networks: one policy and one set of values for any number of robots and targets (issue 40).

A robot's observation is read as entities, never as a flat vector of a fixed size:

* **itself**: the layout's own blocks (``own_velocity``; ``own_position`` only if asked, since the walls
  move with the arena's size and the policy does not see them; a range ``scan`` where the world has one);
* **each target k**: its offset T_k - A_i, the length of it, and its relation to the peers, computed here
  from the same observation: how near the nearest peer is to it and how many peers are nearer to it
  than this robot (capped at :data:`CLOSER_CAP`), with its velocity where the world observes one (C);
* **each peer j**: its offset A_j - A_i, the length of it, and how near the peer is to its own nearest
  target.

The relation features are the input stage of the network, not a controller: they say who is near what,
and the network learns what to do about it. Padded records (``*_mask`` blocks) are masked out.

Each entity kind has its encoder (two ReLU layers of width H, shared by every entity of the kind); the
robot pools its targets and its peers with masked dot-product attention (``heads`` heads of key size
``key_dim``, the robot's own embedding as the query; head h pools the h-th slice of the embeddings),
so the input size never depends on N or M. The policy's mean is ``tanh`` of an MLP on [self, pooled
targets, pooled peers]. The values (:class:`EntityCritic`) have encoders of their own; the TDec form has
one shared head evaluated per target, V(o_i, target_k), on [self, target k, pooled targets, pooled
peers], so the decomposition holds for any M; other sub-tasks and the holistic twin's one value read
[self, pooled targets, pooled peers].

Acting is bit-identical on every CPU: :func:`policy_mean_numpy` runs the policy with products and
pairwise sums in one fixed order (:func:`~tdec_policy.core.nets.matmul_fixed_order`,
:func:`sum_fixed_order`), ``tanh`` and ``exp`` built from correctly rounded float32 operations only
(:func:`~tdec_policy.core.nets.tanh_fixed_order`, :func:`exp_fixed_order`); the torch forward
(:class:`EntityPolicy`) is what trains and agrees with it to float32 rounding.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tdec_policy.core.nets import layout_blocks, matmul_fixed_order, tanh_fixed_order
from tdec_sim.core.scenarios.obstacles import PEER_FIELDS, TARGET_FIELDS

CLOSER_CAP = 3.0  # "peers nearer to this target than me" saturates here: 0, 1, 2 and "3 or more"
NO_ENTITY_DISTANCE = 8.0  # the distance feature where there is no peer or target to measure to
ENTITY_FORMAT = 2  # version of the exported actor's tensors (1: before the policy's form, always "pool")

# The blocks an entity view reads. B and C ("relative"): every target's and every peer's offset, in the world's
# order; the relations are computed here. The obstacles world ("records"): the nearest targets and peers as
# padded records of named fields (tdec_sim.core.scenarios.obstacles: TARGET_FIELDS, PEER_FIELDS), its relation
# (the nearest other robot's free-space distance to the target) in the record; with ``critic_records`` it adds
# every target's record in the world's order, which only the values read (centralised training).
SELF_BLOCKS = ("own_velocity", "own_heading")
TARGET_BLOCK, TARGET_VELOCITY_BLOCK, TARGET_MASK_BLOCK = "target_relative_positions", "target_velocities", "target_mask"
PEER_BLOCK, PEER_MASK_BLOCK = "other_robot_relative_positions", "peer_mask"
PEER_BLOCK_ALIASES = (PEER_BLOCK, "peer_relative_positions")
SCAN_BLOCK = "scan"
TARGET_RECORDS, PEER_RECORDS, CRITIC_TARGET_RECORDS = "nearest_targets", "nearest_peers", "target_records"
KNOWN_BLOCKS = frozenset({"own_position", *SELF_BLOCKS, TARGET_BLOCK, TARGET_VELOCITY_BLOCK, TARGET_MASK_BLOCK,
                          *PEER_BLOCK_ALIASES, PEER_MASK_BLOCK, SCAN_BLOCK, TARGET_RECORDS, PEER_RECORDS,
                          CRITIC_TARGET_RECORDS})
RELATIVE, RECORDS = 0, 1  # the two schemas


@dataclass(frozen=True)
class EntityLayout:
    """Where one robot's observation holds itself, its targets and its peers: (start, size) pairs, size 0 for
    a block the world does not have. ``own`` lists the self blocks in order (own_position first if used, the
    scan last). ``schema``: RELATIVE (offsets, B and C) or RECORDS (the obstacles world's records)."""

    obs_dim: int
    own: tuple[tuple[int, int], ...]
    targets: tuple[int, int]  # start, number of records
    target_velocities: int  # start (-1: none; RELATIVE only)
    target_mask: int  # start (-1: every record is real; RELATIVE only, RECORDS carry their own)
    peers: tuple[int, int]
    peer_mask: int
    schema: int = RELATIVE

    @classmethod
    def from_layout(cls, layout: Sequence[tuple[str, int]], own_position: bool = False,
                    critic: bool = False) -> EntityLayout:
        """The view of an observation layout with targets; ValueError otherwise. ``critic``: the values' view, which
        reads every target in the world's order where the layout has it (``target_records``)."""
        names = [name for name, _ in layout]
        unknown = [n for n in names if n not in KNOWN_BLOCKS]
        if (TARGET_BLOCK not in names and TARGET_RECORDS not in names) or unknown:
            why = (f"it has unknown blocks {unknown}" if unknown else
                   f"it has neither {TARGET_BLOCK} nor {TARGET_RECORDS}")
            raise ValueError(f"an entity policy reads robots, targets and peers from the observation layout; {why} "
                             f"(layout: {names or 'none'})")
        blocks = layout_blocks(layout)
        own = [blocks[n] for n in (("own_position",) if own_position else ()) + SELF_BLOCKS + (SCAN_BLOCK,)
               if n in blocks]
        dim = sum(size for _, size in layout)
        if TARGET_RECORDS in blocks:
            t0, tsize = blocks[CRITIC_TARGET_RECORDS if critic and CRITIC_TARGET_RECORDS in blocks else TARGET_RECORDS]
            p0, psize = blocks.get(PEER_RECORDS, (0, 0))
            return cls(obs_dim=dim, own=tuple(own), targets=(t0, tsize // len(TARGET_FIELDS)), target_velocities=-1,
                       target_mask=-1, peers=(p0, psize // len(PEER_FIELDS)), peer_mask=-1, schema=RECORDS)
        t0, tsize = blocks[TARGET_BLOCK]
        peer_name = next((n for n in PEER_BLOCK_ALIASES if n in blocks), None)
        p0, psize = blocks[peer_name] if peer_name else (0, 0)
        return cls(obs_dim=dim, own=tuple(own), targets=(t0, tsize // 2),
                   target_velocities=blocks.get(TARGET_VELOCITY_BLOCK, (-1, 0))[0],
                   target_mask=blocks.get(TARGET_MASK_BLOCK, (-1, 0))[0], peers=(p0, psize // 2),
                   peer_mask=blocks.get(PEER_MASK_BLOCK, (-1, 0))[0])

    @property
    def self_dim(self) -> int:
        return sum(size for _, size in self.own)

    @property
    def target_dim(self) -> int:
        if self.schema == RECORDS:
            return len(TARGET_FIELDS)  # the record's fields but "present", and "I am the nearest robot"
        return 5 + (2 if self.target_velocities >= 0 else 0)

    @property
    def peer_dim(self) -> int:
        return len(PEER_FIELDS) if self.schema == RECORDS else 4

    def kind(self) -> tuple[int, int, int]:
        """What a network trained on this view needs of another team's view: the same feature sizes."""
        return (self.self_dim, self.target_dim, self.peer_dim)

    def as_tensor(self) -> torch.Tensor:
        own = [v for block in self.own for v in block]
        values = [self.obs_dim, len(self.own), *own, *self.targets, self.target_velocities, self.target_mask,
                  *self.peers, self.peer_mask, self.schema]
        return torch.tensor(values, dtype=torch.int64)

    @classmethod
    def from_tensor(cls, tensor: torch.Tensor) -> EntityLayout:
        v = [int(x) for x in tensor.tolist()]
        k = v[1]
        own = tuple((v[2 + 2 * j], v[3 + 2 * j]) for j in range(k))
        r = v[2 + 2 * k:]
        return cls(obs_dim=v[0], own=own, targets=(r[0], r[1]), target_velocities=r[2], target_mask=r[3],
                   peers=(r[4], r[5]), peer_mask=r[6], schema=r[7])


@dataclass
class EntityInputs:
    """A batch of robots' entities (float32 numpy): self [..., Fs], targets [..., M, Ft] and their mask [..., M],
    peers [..., P, Fp] and their mask [..., P] (1 real, 0 padding)."""

    own: np.ndarray
    targets: np.ndarray
    target_mask: np.ndarray
    peers: np.ndarray
    peer_mask: np.ndarray

    def torch(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in vars(self).items()}

    def rows(self, index: np.ndarray) -> EntityInputs:
        return EntityInputs(*(v[index] for v in vars(self).values()))


def _length(xy: np.ndarray) -> np.ndarray:
    """|(x, y)| over the last axis in float32: two products, one sum, one correctly rounded sqrt."""
    return np.sqrt(xy[..., 0] * xy[..., 0] + xy[..., 1] * xy[..., 1])


def entity_inputs(view: EntityLayout, obs: np.ndarray) -> EntityInputs:
    """The entities of observations [..., D] (float32 throughout, the same bits on every CPU)."""
    x = np.asarray(obs, np.float32)
    lead = x.shape[:-1]
    own = [x[..., s:s + n] for s, n in view.own]
    own_x = np.concatenate(own, axis=-1) if own else np.zeros((*lead, 0), np.float32)
    if view.schema == RECORDS:
        return _record_inputs(view, x, own_x)
    t0, m = view.targets
    p0, p = view.peers
    t = x[..., t0:t0 + 2 * m].reshape(*lead, m, 2)
    q = x[..., p0:p0 + 2 * p].reshape(*lead, p, 2)
    tmask = (x[..., view.target_mask:view.target_mask + m] > 0.5 if view.target_mask >= 0
             else np.ones((*lead, m), bool))
    pmask = (x[..., view.peer_mask:view.peer_mask + p] > 0.5 if view.peer_mask >= 0 else np.ones((*lead, p), bool))
    far = np.float32(NO_ENTITY_DISTANCE)
    d_t = _length(t)  # [..., M]
    d_p = _length(q)  # [..., P]
    gap = _length(t[..., None, :, :] - q[..., :, None, :])  # [..., P, M]: |T_k - A_j|
    gap = np.where(pmask[..., :, None] & tmask[..., None, :], gap, far)
    nearest_peer = gap.min(axis=-2) if p else np.full((*lead, m), far, np.float32)  # [..., M]
    closer = ((gap < d_t[..., None, :]) & pmask[..., :, None]).sum(axis=-2) if p else np.zeros((*lead, m))
    closer = np.minimum(closer, CLOSER_CAP).astype(np.float32)
    peer_target = gap.min(axis=-1) if m else np.full((*lead, p), far, np.float32)  # [..., P]
    target_parts = [t, d_t[..., None], nearest_peer[..., None], closer[..., None]]
    if view.target_velocities >= 0:
        v0 = view.target_velocities
        target_parts.append(x[..., v0:v0 + 2 * m].reshape(*lead, m, 2))
    targets = np.concatenate(target_parts, axis=-1).astype(np.float32)
    peers = np.concatenate([q, d_p[..., None], peer_target[..., None]], axis=-1).astype(np.float32)
    targets = np.where(tmask[..., None], targets, np.float32(0.0))
    peers = np.where(pmask[..., None], peers, np.float32(0.0))
    return EntityInputs(own_x.astype(np.float32), targets, tmask.astype(np.float32), peers, pmask.astype(np.float32))


def _record_inputs(view: EntityLayout, x: np.ndarray, own_x: np.ndarray) -> EntityInputs:
    """The obstacles world's records: a target's fields but "present", then whether this robot is nearer to it
    along free space than every other robot (its ``distance`` below ``other_distance``); a peer's fields but
    "present", then the length of its offset."""
    lead = x.shape[:-1]
    (t0, m), (p0, p) = view.targets, view.peers
    rt, rp = len(TARGET_FIELDS), len(PEER_FIELDS)
    t = x[..., t0:t0 + rt * m].reshape(*lead, m, rt)
    q = x[..., p0:p0 + rp * p].reshape(*lead, p, rp)
    present_t, present_p = TARGET_FIELDS.index("present"), PEER_FIELDS.index("present")
    tmask, pmask = t[..., present_t] > 0.5, q[..., present_p] > 0.5
    mine = (t[..., TARGET_FIELDS.index("distance")] < t[..., TARGET_FIELDS.index("other_distance")])
    targets = np.concatenate([np.delete(t, present_t, axis=-1), mine.astype(np.float32)[..., None]], axis=-1)
    xy = [PEER_FIELDS.index("dx"), PEER_FIELDS.index("dy")]
    peers = np.concatenate([np.delete(q, present_p, axis=-1), _length(q[..., xy])[..., None]], axis=-1)
    targets = np.where(tmask[..., None], targets, np.float32(0.0)).astype(np.float32)
    peers = np.where(pmask[..., None], peers, np.float32(0.0)).astype(np.float32)
    return EntityInputs(own_x.astype(np.float32), targets, tmask.astype(np.float32), peers, pmask.astype(np.float32))


# ---- fixed-order numpy arithmetic ------------------------------------------------------------------------

def sum_fixed_order(x: np.ndarray, axis: int) -> np.ndarray:
    """Sum over ``axis`` as a pairwise tree of whole-array adds (the first half of the terms added to the
    second, the odd last one carried), the order :func:`~tdec_policy.core.nets.matmul_fixed_order` uses:
    the same bits on every CPU. An empty axis sums to zeros."""
    terms = np.moveaxis(np.asarray(x), axis, 0)
    if terms.shape[0] == 0:
        return np.zeros(terms.shape[1:], terms.dtype)
    while (n := terms.shape[0]) > 1:
        half = n // 2
        paired = terms[:half] + terms[half:2 * half]
        terms = np.concatenate([paired, terms[2 * half:]], axis=0) if n % 2 else paired
    return terms[0]


_LOG2E = np.float32(1.44269504088896341)
_LN2_HI, _LN2_LO = np.float32(0.693359375), np.float32(-2.12194440e-4)  # Cephes' split of ln 2
_EXP_POLY = tuple(np.float32(c) for c in (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
                                          1.6666665459e-1, 5.0000001201e-1))
EXP_LOW = -80.0  # exp_fixed_order clips below here: e^-80 is still a normal float32, so ldexp stays exact


def exp_fixed_order(x: np.ndarray) -> np.ndarray:
    """exp in float32 from correctly rounded multiplies and adds, a floor and an exact ``ldexp``: Cephes'
    ``expf`` (within ~1 ulp), evaluated one whole-array operation at a time, so every CPU gets the same bits
    (``np.exp`` dispatches by CPU). For x in [-80, 88]; lower values are clipped to -80 (softmax uses x <= 0)."""
    x = np.clip(np.asarray(x, np.float32), np.float32(EXP_LOW), np.float32(88.0))
    n = np.floor(x * _LOG2E + np.float32(0.5))
    r = x - n * _LN2_HI
    r = r - n * _LN2_LO
    p = np.full_like(r, _EXP_POLY[0])
    for c in _EXP_POLY[1:]:
        p = p * r
        p = p + c
    p = p * (r * r)
    p = p + r
    p = p + np.float32(1.0)
    return np.ldexp(p, n.astype(np.int32)).astype(np.float32)


def _linear_np(x: np.ndarray, weight: np.ndarray, bias: np.ndarray | None, fast: bool = False) -> np.ndarray:
    """x [..., in] @ weight [in, out] (+ bias) in the fixed order (``fast``: by BLAS, in its own order)."""
    lead = x.shape[:-1]
    flat = x.reshape(-1, x.shape[-1])
    if fast:
        out = flat @ weight
    else:
        out = matmul_fixed_order(flat, weight) if flat.shape[0] else np.zeros((0, weight.shape[1]), np.float32)
    out = out.reshape(*lead, weight.shape[1])
    return out if bias is None else out + bias


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, np.float32(0.0))


# ---- the networks --------------------------------------------------------------------------------------

class EntityEncoder(nn.Module):
    """Per-kind encoders and the robot's attention over its targets and over its peers."""

    def __init__(self, self_dim: int, target_dim: int, peer_dim: int, hidden: int, heads: int, key_dim: int) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(f"the entity width {hidden} must be a multiple of the attention heads {heads}")
        self.hidden, self.heads, self.key_dim = hidden, heads, key_dim
        self.self1, self.self2 = nn.Linear(max(self_dim, 1), hidden), nn.Linear(hidden, hidden)
        self.self_dim = self_dim
        self.target1, self.target2 = nn.Linear(target_dim, hidden), nn.Linear(hidden, hidden)
        self.peer1, self.peer2 = nn.Linear(peer_dim, hidden), nn.Linear(hidden, hidden)
        self.target_query, self.target_key = nn.Linear(hidden, heads * key_dim), nn.Linear(hidden, heads * key_dim,
                                                                                          bias=False)
        self.peer_query, self.peer_key = nn.Linear(hidden, heads * key_dim), nn.Linear(hidden, heads * key_dim,
                                                                                      bias=False)

    def _own(self, own: torch.Tensor) -> torch.Tensor:
        x = own if self.self_dim else torch.zeros(*own.shape[:-1], 1)
        return torch.relu(self.self2(torch.relu(self.self1(x))))

    def _pool(self, query: nn.Linear, key: nn.Linear, h: torch.Tensor, e: torch.Tensor,
              mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked dot-product attention of the robot (h [B, H]) over entities e [B, K, H]: the pooled [B, H] and
        the weights [B, K, heads]."""
        b, k = e.shape[0], e.shape[1]
        if k == 0:
            return torch.zeros(b, self.hidden), torch.zeros(b, 0, self.heads)
        q = query(h).view(b, 1, self.heads, self.key_dim)
        keys = key(e).view(b, k, self.heads, self.key_dim)
        scores = (q * keys).sum(-1) * (1.0 / math.sqrt(self.key_dim))  # [B, K, heads]
        valid = mask[..., None] > 0.5
        top = scores.masked_fill(~valid, -1e30).max(dim=1, keepdim=True).values.detach()
        weights = torch.exp((scores - top).clamp(min=EXP_LOW)) * valid
        weights = weights / weights.sum(dim=1, keepdim=True).clamp(min=1e-30)
        values = e.view(b, k, self.heads, self.hidden // self.heads)
        return (weights[..., None] * values).sum(1).reshape(b, self.hidden), weights

    def forward(self, x: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(the robot's embedding [B, H], its targets' [B, M, H], the context [self, targets, peers] [B, 3H])."""
        return self.forward_with_weights(x)[:3]

    def forward_with_weights(self, x: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """:meth:`forward` and the attention weights over the targets [B, M, heads]."""
        h = self._own(x["own"])
        e_t = torch.relu(self.target2(torch.relu(self.target1(x["targets"]))))
        e_p = torch.relu(self.peer2(torch.relu(self.peer1(x["peers"]))))
        pooled_t, weights = self._pool(self.target_query, self.target_key, h, e_t, x["target_mask"])
        pooled_p, _ = self._pool(self.peer_query, self.peer_key, h, e_p, x["peer_mask"])
        return h, e_t, torch.cat([h, pooled_t, pooled_p], -1), weights


POLICY_FORMS = ("choice", "pool", "pick")


class EntityPolicy(nn.Module):
    """The policy over the robot's context (entity embeddings of ``width``; MLPs of ``hidden``).

    ``form="choice"``: a mixture with one component per target and one for none. Component k's weight is a
    softmax over learned scores of [context, target k], its mean ``tanh`` of an MLP on [context, target k]
    (on the context alone for none): the policy picks a target and steers to it, both learned. Acting
    deterministically it takes the most probable component's mean; its log-density (PPO's ratio) is the
    mixture's. Pooled attention alone blurs the targets: measured on B (``docs/experiments/
    one_model_any_team.md``), robots stopped 0.15-0.5 m short of their target with 0.4 of the attention on it.
    ``form="pool"``: the mean is ``tanh`` of an MLP on the context alone. ``form="pick"``: the same MLP reads the
    context and the embedding of the target the attention weighs most (summed over its heads; the first on
    ties): the soft pooling trains the attention, the picked target's own embedding steers without its blur.
    """

    def __init__(self, kind: tuple[int, int, int], act_dim: int, width: int, hidden: Sequence[int], heads: int,
                 key_dim: int, form: str = "choice") -> None:
        super().__init__()
        if form not in POLICY_FORMS:
            raise ValueError(f"the entity policy's form is one of {POLICY_FORMS}, not {form!r}")
        self.form, self.width = form, width
        self.encoder = EntityEncoder(*kind, width, heads, key_dim)
        hidden = [int(h) for h in hidden]
        if form in ("pool", "pick"):
            inputs = (3 if form == "pool" else 4) * width
            self.head = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise([inputs, *hidden, act_dim]))
            return
        top = hidden[0]
        self.pick_context, self.pick_entity = nn.Linear(3 * width, top), nn.Linear(width, top, bias=False)
        self.pick_out = nn.Linear(top, 1)
        self.steer_context, self.steer_entity = nn.Linear(3 * width, top), nn.Linear(width, top, bias=False)
        self.steer = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise([*hidden, act_dim]))

    def components(self, x: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The choice form's log-weights [B, M + 1] (the last: no target) and component means [B, M + 1, A]."""
        _, e_t, ctx = self.encoder(x)
        b = ctx.shape[0]
        e = torch.cat([e_t, torch.zeros(b, 1, self.width)], 1)
        valid = torch.cat([x["target_mask"], torch.ones(b, 1)], 1) > 0.5
        scores = self.pick_out(torch.relu(self.pick_context(ctx)[:, None] + self.pick_entity(e)))[..., 0]
        log_weights = torch.log_softmax(scores.masked_fill(~valid, -1e9), dim=-1)
        z = torch.relu(self.steer_context(ctx)[:, None] + self.steer_entity(e))
        for j, layer in enumerate(self.steer):
            z = layer(z)
            if j < len(self.steer) - 1:
                z = torch.relu(z)
        return log_weights, torch.tanh(z)

    def log_prob(self, x: dict[str, torch.Tensor], act: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
        """log pi(act | x) [B] of the Gaussian (pool) or of the mixture of Gaussians (choice), std exp(log_std)."""
        def gaussian(mean: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            z = (a - mean) / log_std.exp()
            return (-0.5 * z.square() - log_std - 0.5 * math.log(2.0 * math.pi)).sum(-1)

        if self.form != "choice":
            return gaussian(self(x), act)
        log_weights, means = self.components(x)
        return torch.logsumexp(log_weights + gaussian(means, act[:, None, :]), dim=-1)

    def forward(self, x: dict[str, torch.Tensor]) -> torch.Tensor:
        """The deterministic action [B, A]: the mean (pool), the most probable component's mean (choice)."""
        if self.form == "choice":
            log_weights, means = self.components(x)
            pick = log_weights.argmax(-1)
            return means[torch.arange(len(pick)), pick]
        _, e_t, z, weights = self.encoder.forward_with_weights(x)
        if self.form == "pick":
            z = torch.cat([z, _picked(e_t, weights)], -1)
        for j, layer in enumerate(self.head):
            z = layer(z)
            if j < len(self.head) - 1:
                z = torch.relu(z)
        return torch.tanh(z)


def _picked(e_t: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The embedding [B, H] of the target with the largest attention weight summed over heads (zeros: none)."""
    if e_t.shape[1] == 0:
        return torch.zeros(e_t.shape[0], e_t.shape[2])
    summed = weights.detach().sum(-1)
    index = summed.argmax(-1)
    return e_t[torch.arange(len(index)), index] * (summed.max(-1).values > 0)[:, None]  # no real target: none


class EntityCritic(nn.Module):
    """The values: one shared head per target (the TDec form, ``per_target``) and ``others`` values on the
    robot's context (other sub-tasks, or the holistic twin's one value)."""

    def __init__(self, kind: tuple[int, int, int], width: int, hidden: Sequence[int], heads: int, key_dim: int,
                 per_target: bool, others: int) -> None:
        super().__init__()
        top = int(hidden[0])
        self.per_target, self.others = per_target, others
        self.encoder = EntityEncoder(*kind, width, heads, key_dim)
        if per_target:  # the first layer on [context, target k], its context part computed once for every k
            self.target_context, self.target_entity = nn.Linear(3 * width, top), nn.Linear(width, top, bias=False)
            self.target_out = nn.Linear(top, 1)
        self.other_head = nn.Sequential(nn.Linear(3 * width, top), nn.ReLU(), nn.Linear(top, others)) \
            if others else None

    def forward(self, x: dict[str, torch.Tensor]) -> torch.Tensor:
        """Values [B, M + others] (TDec: one per target, then the other sub-tasks) or [B, others]."""
        _, e_t, ctx = self.encoder(x)
        out = []
        if self.per_target:
            hidden = torch.relu(self.target_context(ctx)[:, None, :] + self.target_entity(e_t))  # [B, M, top]
            out.append(self.target_out(hidden)[..., 0])
        if self.other_head is not None:
            out.append(self.other_head(ctx))
        return torch.cat(out, -1)


# ---- the deployed actor --------------------------------------------------------------------------------

def policy_arrays(policy: EntityPolicy) -> dict[str, np.ndarray]:
    """Zero-copy numpy views of the policy's weights as [in, out] (transposes of nn.Linear's [out, in]):
    an optimiser step or ``load_state_dict`` shows in them without a copy."""
    return {name: (p.detach().numpy().T if name.endswith("weight") else p.detach().numpy())
            for name, p in policy.named_parameters()}


def _pool_np(w: dict[str, np.ndarray], prefix: str, h: np.ndarray, e: np.ndarray, mask: np.ndarray,
             heads: int, key_dim: int, fast: bool) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`EntityEncoder._pool` in the fixed order: h [N, H], e [N, K, H], mask [N, K] -> [N, H], and the
    weights [N, K, heads]."""
    n, k, width = e.shape
    if k == 0:
        return np.zeros((n, width), np.float32), np.zeros((n, 0, heads), np.float32)
    total_of = (lambda v, axis: v.sum(axis=axis)) if fast else sum_fixed_order
    q = _linear_np(h, w[f"encoder.{prefix}_query.weight"], w[f"encoder.{prefix}_query.bias"], fast).reshape(
        n, 1, heads, key_dim)
    keys = _linear_np(e, w[f"encoder.{prefix}_key.weight"], None, fast).reshape(n, k, heads, key_dim)
    scores = total_of(q * keys, -1) * np.float32(1.0 / math.sqrt(key_dim))  # [N, K, heads]
    valid = (mask > 0.5)[..., None]
    top = np.where(valid, scores, np.float32(-1e30)).max(axis=1, keepdims=True)
    shifted = np.maximum(scores - top, np.float32(EXP_LOW))
    weights = (np.exp(shifted) if fast else exp_fixed_order(shifted)) * valid
    total = total_of(weights, 1)[:, None, :]
    weights = weights / np.maximum(total, np.float32(1e-30))
    values = e.reshape(n, k, heads, width // heads)
    return total_of(weights[..., None] * values, 1).reshape(n, width), weights


def _context_np(w: dict[str, np.ndarray], x: EntityInputs, heads: int, key_dim: int,
                fast: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:class:`EntityEncoder` in numpy: the targets' embeddings [N, M, W], the context [N, 3W] and the target
    attention's weights [N, M, heads]."""
    own = x.own if x.own.shape[-1] else np.zeros((*x.own.shape[:-1], 1), np.float32)

    def mlp2(v: np.ndarray, name: str) -> np.ndarray:
        v = _relu(_linear_np(v, w[f"encoder.{name}1.weight"], w[f"encoder.{name}1.bias"], fast))
        return _relu(_linear_np(v, w[f"encoder.{name}2.weight"], w[f"encoder.{name}2.bias"], fast))

    h, e_t, e_p = mlp2(own, "self"), mlp2(x.targets, "target"), mlp2(x.peers, "peer")
    pooled_t, weights = _pool_np(w, "target", h, e_t, x.target_mask, heads, key_dim, fast)
    ctx = np.concatenate([h, pooled_t, _pool_np(w, "peer", h, e_p, x.peer_mask, heads, key_dim, fast)[0]], axis=-1)
    return e_t, ctx, weights


def _mlp_np(w: dict[str, np.ndarray], prefix: str, z: np.ndarray, fast: bool) -> np.ndarray:
    """The ReLU MLP ``prefix.0``, ``prefix.1``, ... (linear output) in numpy."""
    layers = sorted({int(name.split(".")[1]) for name in w if name.startswith(f"{prefix}.")})
    for j in layers:
        z = _linear_np(z, w[f"{prefix}.{j}.weight"], w[f"{prefix}.{j}.bias"], fast)
        if j < layers[-1]:
            z = _relu(z)
    return z


def choice_scores_numpy(w: dict[str, np.ndarray], e_t: np.ndarray, ctx: np.ndarray, mask: np.ndarray,
                        fast: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The choice form's scores [N, M + 1] (-inf where a record is padding; the last: no target) and the
    entities they score [N, M + 1, W] (zeros for none)."""
    n, _, width = e_t.shape
    e = np.concatenate([e_t, np.zeros((n, 1, width), np.float32)], axis=1)
    hidden = _relu(_linear_np(ctx, w["pick_context.weight"], w["pick_context.bias"], fast)[:, None, :]
                   + _linear_np(e, w["pick_entity.weight"], None, fast))
    scores = _linear_np(hidden, w["pick_out.weight"], w["pick_out.bias"], fast)[..., 0]
    valid = np.concatenate([mask > 0.5, np.ones((n, 1), bool)], axis=1)
    return np.where(valid, scores, np.float32(-np.inf)), e


def choice_means_numpy(w: dict[str, np.ndarray], ctx: np.ndarray, chosen: np.ndarray, fast: bool = False) -> np.ndarray:
    """The means [N, A] of the components whose entities ``chosen`` [N, W] are."""
    z = _relu(_linear_np(ctx, w["steer_context.weight"], w["steer_context.bias"], fast)
              + _linear_np(chosen, w["steer_entity.weight"], None, fast))
    return tanh_fixed_order(_mlp_np(w, "steer", z, fast))


def policy_mean_numpy(w: dict[str, np.ndarray], x: EntityInputs, heads: int, key_dim: int,
                      fast: bool = False, rng: np.random.Generator | None = None) -> np.ndarray:
    """:class:`EntityPolicy`'s deterministic action [N, A] for N robots' entities, bit-identical on every CPU
    (the choice form: its most probable component's mean, the first on ties). ``fast`` computes the same by BLAS
    and numpy's own loops (CPU-dependent in the last bits): training's exploring rollouts, where 20-60 times the
    speed matters and no bit is compared; with ``rng`` too, the choice form samples its component."""
    e_t, ctx, weights = _context_np(w, x, heads, key_dim, fast)
    if "head.0.weight" in w:
        if w["head.0.weight"].shape[0] == 4 * e_t.shape[-1]:  # pick: the most weighed target's own embedding too
            picked = np.zeros((len(ctx), e_t.shape[-1]), np.float32)
            if e_t.shape[1]:
                summed = weights.sum(-1) if fast else sum_fixed_order(weights, axis=-1)
                picked = e_t[np.arange(len(ctx)), summed.argmax(-1)] * (summed.max(-1) > 0)[:, None]
            ctx = np.concatenate([ctx, picked], axis=-1)
        return tanh_fixed_order(_mlp_np(w, "head", ctx, fast))
    scores, e = choice_scores_numpy(w, e_t, ctx, x.target_mask, fast)
    if rng is None:
        pick = scores.argmax(-1)
    else:
        weights = np.exp(scores - scores.max(-1, keepdims=True))
        cumulative = np.cumsum(weights / weights.sum(-1, keepdims=True), axis=-1)
        pick = np.minimum((cumulative < rng.random((len(scores), 1))).sum(-1), scores.shape[-1] - 1)
    return choice_means_numpy(w, ctx, e[np.arange(len(pick)), pick], fast)


def actor_config(kind: tuple[int, int, int], act_dim: int, width: int, hidden: Sequence[int], heads: int,
                 key_dim: int, own_position: bool, form: str = "choice") -> torch.Tensor:
    """The architecture of an exported entity actor, as the int64 tensor ``entity_actor`` of its state dict."""
    return torch.tensor([ENTITY_FORMAT, *kind, act_dim, width, heads, key_dim, int(own_position),
                         POLICY_FORMS.index(form), len(hidden), *[int(h) for h in hidden]], dtype=torch.int64)


class EntityActor:
    """A robot's deterministic entity policy for one team's observation layout, acting in the fixed-order
    numpy forward: what ``tdec eval``, the agent and the deploy nodes run. The same weights serve any team
    (:meth:`for_layout`); ``obs_dim`` is this team's observation size."""

    def __init__(self, state: dict[str, torch.Tensor], layout: Sequence[tuple[str, int]] | EntityLayout | None = None):
        cfg = [int(v) for v in state["entity_actor"].tolist()]
        if cfg[0] not in (1, ENTITY_FORMAT):
            raise ValueError(f"entity actor format {cfg[0]}, this tdec reads 1 and {ENTITY_FORMAT}")
        if cfg[0] == 1:
            cfg = [*cfg[:9], POLICY_FORMS.index("pool"), *cfg[9:]]
        self.kind = (cfg[1], cfg[2], cfg[3])
        self.act_dim, self.width, self.heads, self.key_dim = cfg[4], cfg[5], cfg[6], cfg[7]
        self.own_position, self.form = bool(cfg[8]), POLICY_FORMS[cfg[9]]
        self.hidden = tuple(cfg[11:11 + cfg[10]])
        self.state = state
        if layout is None:
            view = EntityLayout.from_tensor(state["entity_layout"])
        elif isinstance(layout, EntityLayout):
            view = layout
        else:
            view = EntityLayout.from_layout(layout, self.own_position)
        if view.kind() != self.kind:
            raise ValueError(f"this entity actor reads entities of sizes {self.kind} (self, target, peer); the "
                             f"layout gives {view.kind()}: another kind of world")
        self.view = view
        self.obs_dim = view.obs_dim
        self._w = {name[len("policy."):]: (t.numpy().T if name.endswith("weight") else t.numpy())
                   for name, t in state.items() if name.startswith("policy.")}

    def for_layout(self, layout: Sequence[tuple[str, int]]) -> EntityActor:
        """The same policy for another team's observation layout."""
        return EntityActor(self.state, layout)

    def act(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """Action [act_dim] for one observation (or [N, act_dim] for N robots' observations [N, D])."""
        x = np.asarray(obs, np.float32)
        one = x.ndim == 1
        x = x.reshape(-1, self.obs_dim)
        out = policy_mean_numpy(self._w, entity_inputs(self.view, x), self.heads, self.key_dim)
        return out[0] if one else out

    def policy(self) -> EntityPolicy:
        """The torch module of these weights (for tests and exports)."""
        module = EntityPolicy(self.kind, self.act_dim, self.width, self.hidden, self.heads, self.key_dim, self.form)
        module.load_state_dict({k[len("policy."):]: v for k, v in self.state.items() if k.startswith("policy.")})
        return module.eval()


def is_entity_actor(state: dict[str, Any]) -> bool:
    return "entity_actor" in state


def load_team_actor(checkpoint: str | Path, layout: Sequence[tuple[str, int]] | None = None, *, robot_id: int = 1,
                    num_agents: int | None = None, num_targets: int | None = None,
                    env_kwargs: dict[str, Any] | None = None) -> EntityActor | Any:
    """The actor a robot of a given team runs, from any checkpoint with actors: the one core loader of the agent
    and deploy nodes (``tdec eval`` and ``tdec render`` act through the learner, in the same forward).

    An entity checkpoint (``eppo``, ``eppo_tdec``) serves a team of any size: the team is an observation
    ``layout`` (the world's ``observation_layout()``), or, without one, the checkpoint's own world rebuilt with
    ``num_agents``, ``num_targets`` and ``env_kwargs`` over its saved arguments (``num_agents=8, env_kwargs=
    {"half_extent": 1.633}``); with none of them, the team it was saved with. Every robot acts with the same
    :class:`EntityActor` (``robot_id`` only has to be one of the team's). Another learner's checkpoint serves
    its own team only: robot ``robot_id``'s plain :class:`~tdec_policy.core.nets.Actor`, and a layout or team
    other than the checkpoint's is refused.
    """
    from tdec_policy.core.checkpoint import check_run_file, load_checkpoint
    from tdec_policy.core.nets import actor_from_state_dict

    ckpt = load_checkpoint(checkpoint)
    check_run_file(ckpt, checkpoint)
    actors = ckpt.get("actors") or []
    if not actors:
        raise ValueError(f"{checkpoint}: algorithm {ckpt['meta'].get('algo')!r} has no actor networks")
    if layout is None and (num_agents or num_targets or env_kwargs):
        layout = team_layout(ckpt["meta"], num_agents, num_targets, env_kwargs)
    if is_entity_actor(actors[0]):
        if layout is not None and num_agents and not 1 <= robot_id <= num_agents:
            raise ValueError(f"robot_id {robot_id} out of range 1..{num_agents}")
        return EntityActor(actors[0], layout)
    own = [(str(n), int(s)) for n, s in ckpt["meta"]["spec"].get("obs_layout", [])]
    if layout is not None and [(str(n), int(s)) for n, s in layout] != own:
        raise ValueError(f"{checkpoint}: a {ckpt['meta'].get('algo')} model drives the team it was trained with "
                         f"(observation layout {own}), not {list(layout)}; eppo and eppo_tdec models drive any team")
    if not 1 <= robot_id <= len(actors):
        raise ValueError(f"robot_id {robot_id} out of range 1..{len(actors)}")
    return actor_from_state_dict(actors[robot_id - 1])


def team_layout(meta: dict[str, Any], num_agents: int | None, num_targets: int | None,
                env_kwargs: dict[str, Any] | None) -> list[tuple[str, int]]:
    """The observation layout of a checkpoint's world (its saved train config) for another team."""
    import json

    from tdec_policy.core.rollout import env_factory

    cfg = meta["train_config"]
    extra = {**(json.loads(cfg.get("env_kwargs") or "{}")), **(env_kwargs or {})}
    if num_agents:
        extra["num_agents"] = num_agents
    if num_targets:
        extra["num_targets"] = num_targets
    env = env_factory(cfg["scenario"], cfg.get("env", ""), num_agents or cfg.get("num_agents", 0),
                      cfg.get("max_steps", 0), json.dumps(extra))()
    return [(str(name), int(size)) for name, size in env.observation_layout()]
