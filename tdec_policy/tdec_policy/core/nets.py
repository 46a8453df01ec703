"""Batched network ensembles and the plain per-robot ``Actor``.

Every learner in tdec keeps its many small networks (the N*M sub-critics of MADPG-TDec, the N
actors, the N*M sub-Q networks of MAQ-TDec, ...) as ONE ensemble whose weights are stacked
along a leading member axis E. A layer is a single ``torch.baddbmm`` over all members, so a
forward/backward pass costs a handful of fused kernels instead of E Python-level module calls —
on a small CPU that per-call overhead, not the arithmetic, is what bounds training speed.

The robot side never sees an ensemble: ``actor_state_dict`` cuts member i out as the state dict
of a plain :class:`Actor` (layer names ``layers.0.weight`` ... as sent in ``ActorWeights``), and
``load_actor`` rebuilds that ``Actor`` from a checkpoint. Both sides act through the one numpy
forward :func:`actor_forward_numpy`, on zero-copy views of the weights.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn


class EnsembleLinear(nn.Module):
    """E independent affine maps ``x[e] @ weight[e] + bias[e]`` evaluated by one ``baddbmm``."""

    def __init__(self, ensemble_size: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.ensemble_size = ensemble_size
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(ensemble_size, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(ensemble_size, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Initialise each member exactly as ``nn.Linear`` would (Kaiming-uniform, fan-in bound)."""
        bound = 1.0 / math.sqrt(self.in_features) if self.in_features > 0 else 0.0
        # nn.Linear's kaiming_uniform_(a=sqrt(5)) reduces to U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``x`` of shape [E, B, in] to [E, B, out]."""
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"ensemble_size={self.ensemble_size}, in={self.in_features}, out={self.out_features}"


class EnsembleMLP(nn.Module):
    """E independent MLPs with ReLU hidden layers and an optional tanh output, batched on axis 0."""

    def __init__(
        self,
        ensemble_size: int,
        in_features: int,
        out_features: int,
        hidden_sizes: Sequence[int] = (64, 64),
        tanh_output: bool = False,
    ) -> None:
        super().__init__()
        sizes = [in_features, *hidden_sizes, out_features]
        self.layers = nn.ModuleList(
            EnsembleLinear(ensemble_size, a, b) for a, b in itertools.pairwise(sizes)
        )
        self.ensemble_size = ensemble_size
        self.in_features = in_features
        self.out_features = out_features
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.tanh_output = tanh_output

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map [E, B, in] to [E, B, out] (differentiable; see :func:`forward_cached` for no-grad)."""
        last = len(self.layers) - 1
        for j, layer in enumerate(self.layers):
            x = layer(x)
            if j < last:
                x = torch.relu(x)
        return torch.tanh(x) if self.tanh_output else x


def forward_cached(layers: Sequence[EnsembleLinear], x: torch.Tensor, acts: list[torch.Tensor]) -> torch.Tensor:
    """Forward pass without autograd that keeps the hidden activations for :func:`backward`.

    Returns the last layer's pre-activation [E, B, out]; ``acts`` receives each post-ReLU
    hidden activation. Call under ``torch.no_grad()`` (ReLU runs in place).
    """
    h = x
    last = len(layers) - 1
    for j, layer in enumerate(layers):
        h = torch.baddbmm(layer.bias, h, layer.weight)
        if j < last:
            h = h.relu_()
            acts.append(h)
    return h


def backward(
    layers: Sequence[EnsembleLinear],
    x: torch.Tensor,
    acts: Sequence[torch.Tensor],
    d_out: torch.Tensor,
    grads: Sequence[torch.Tensor] | None = None,
    input_cols: slice | None = None,
) -> torch.Tensor | None:
    """Hand-written backward pass of :func:`forward_cached` (the same ops autograd would run).

    ``d_out`` is the loss gradient w.r.t. the last pre-activation. Parameter gradients are
    written into ``grads`` (weight, bias, weight, bias, ... views, e.g. of a flat buffer);
    with ``input_cols`` the gradient w.r.t. those input columns is returned. Doing this by
    hand skips autograd's graph bookkeeping, which dominates updates of networks this small.
    """
    d = d_out
    for j in range(len(layers) - 1, -1, -1):
        inp = acts[j - 1] if j > 0 else x
        if grads is not None:
            torch.bmm(inp.transpose(1, 2), d, out=grads[2 * j])
            torch.sum(d, dim=1, keepdim=True, out=grads[2 * j + 1])
        if j > 0:
            w_t = layers[j].weight.transpose(1, 2)
            # A scalar output (critics) makes this an outer product: a broadcast beats bmm.
            d = d * w_t if d.shape[-1] == 1 else torch.bmm(d, w_t)
            d = torch.ops.aten.threshold_backward(d, acts[j - 1], 0.0)
        elif input_cols is not None:
            return torch.bmm(d, layers[0].weight[:, input_cols].transpose(1, 2))
    return None


NumpyLayers = list[tuple[np.ndarray, np.ndarray]]


def numpy_views(layers: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> NumpyLayers:
    """Zero-copy numpy views of (weight [..., in, out], bias [..., out]) tensors.

    The views alias the tensors' storage, so in-place updates of the parameters (an optimiser
    step, ``load_state_dict``) show in them without any copy.
    """
    return [(w.detach().numpy(), b.detach().numpy()) for w, b in layers]


def matmul_fixed_order(h: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``h @ weight`` whose every product and sum is done in one fixed order, on any CPU.

    ``np.matmul`` hands the dot products to BLAS, whose kernel (chosen per CPU: AVX-512, AVX2,
    SSE) sums them in its own order; one rounding difference in an action is then amplified by
    the contact physics over an episode. Here each product is one correctly rounded float32
    multiply and the sum over the input axis is a pairwise tree of whole-array adds (the first
    half of the terms added to the second, until one is left), so the bits depend on the
    IEEE-754 rules alone, never on the CPU, the BLAS or numpy's SIMD dispatch. ``h`` is [in] or
    [..., B, in] against weights [in, out] or [..., in, out], as ``np.matmul`` broadcasts them.
    ``np.add.accumulate`` (in order by definition) took 2.5x the tree's time and a loop of
    in-place adds 5x, on [3, 1, 64] x [3, 64, 64]; BLAS takes a twentieth.
    """
    terms = h[:, None] * weight if h.ndim == 1 else h[..., :, :, None] * weight[..., None, :, :]
    while (n := terms.shape[-2]) > 1:
        half = n // 2
        paired = terms[..., :half, :] + terms[..., half : 2 * half, :]
        terms = np.concatenate([paired, terms[..., 2 * half :, :]], axis=-2) if n % 2 else paired
    return terms[..., 0, :]


# Eigen's float32 tanh (13/6-degree rational minimax, within ~2 ulp; also onnxruntime's MLAS tanh).
TANH_CLAMP = np.float32(7.90531110763549805)
TANH_NUMERATOR = tuple(np.float32(c) for c in (
    -2.76076847742355e-16, 2.00018790482477e-13, -8.60467152213735e-11, 5.12229709037114e-08,
    1.48572235717979e-05, 6.37261928875436e-04, 4.89352455891786e-03))
TANH_DENOMINATOR = tuple(np.float32(c) for c in (
    1.19825839466702e-06, 1.18534705686654e-04, 2.26843463243900e-03, 4.89352518554385e-03))


def tanh_fixed_order(x: np.ndarray) -> np.ndarray:
    """tanh in float32 by plain multiplies, adds and one divide, identical on every CPU.

    ``np.tanh`` dispatches by CPU (its AVX2 and SSE loops differ in the last bit here, and
    AVX-512 machines have their own); a rational form evaluated one whole-array operation at a
    time (never fused) leaves only correctly rounded IEEE-754 steps.
    """
    x = np.clip(np.asarray(x, np.float32), -TANH_CLAMP, TANH_CLAMP)
    x2 = x * x
    p = np.full_like(x, TANH_NUMERATOR[0])
    for c in TANH_NUMERATOR[1:]:
        p *= x2
        p += c
    q = np.full_like(x, TANH_DENOMINATOR[0])
    for c in TANH_DENOMINATOR[1:]:
        q *= x2
        q += c
    p *= x
    p /= q
    return p


def mlp_forward_numpy(layers: NumpyLayers, x: np.ndarray) -> np.ndarray:
    """An MLP with ReLU hidden layers and a linear output in numpy, bit-identical on every CPU.

    ``layers`` holds [..., in, out] weights and biases broadcastable to the layer outputs, e.g.
    one :class:`Actor` (weights [in, out], ``x`` [in]) or an ensemble (weights [E, in, out],
    biases [E, 1, out], ``x`` [E, 1, in]). Every acting path (training's rollouts, ``tdec eval``,
    the agent and deploy nodes) goes through here, so a published model takes the same actions,
    and gives the same evaluation, on any x86-64 machine (:func:`matmul_fixed_order`). Acting is
    one observation per agent, far too small for torch's per-op dispatch.
    """
    h = np.asarray(x, np.float32)
    last = len(layers) - 1
    for j, (weight, bias) in enumerate(layers):
        h = matmul_fixed_order(h, weight) + bias
        if j < last:
            np.maximum(h, 0.0, out=h)
    return h


def actor_forward_numpy(layers: NumpyLayers, obs: np.ndarray) -> np.ndarray:
    """The actor (:func:`mlp_forward_numpy` with a tanh output, :func:`tanh_fixed_order`)."""
    return tanh_fixed_order(mlp_forward_numpy(layers, obs))


def layout_blocks(layout: Sequence[tuple[str, int]]) -> dict[str, tuple[int, int]]:
    """Each named block of an observation layout as (start, size)."""
    starts, start = {}, 0
    for name, size in layout:
        starts[name] = (start, size)
        start += size
    return starts


class EgocentricOrder:
    """Puts an observation's targets and peer robots in order of their distance to the observing robot.

    B's and C's observations list the targets in the world's order and the peers by id, so a policy
    must learn every permutation of them; in this order robot i reads "my nearest target, my second
    nearest, ...; my nearest peer, ...", the same for every robot and every layout. That symmetry is
    what lets a shared policy learn the assignment (issue 23's screens: 82 % of B's episodes covered
    after 6 CPU-min against 1 % in the world's order). Targets' velocity blocks (C) follow their
    targets. Distances are compared as float32 ``dx*dx + dy*dy`` (correctly rounded operations only)
    and ties keep the world's order (a stable sort), so every machine orders alike.

    ``spec``: start of the target relative positions, number of targets, start of the target
    velocities (-1: none), start of the peers' relative positions, number of peers. Stored as an
    int64 tensor ``input_order`` in an :class:`Actor`'s state dict, so a deployed actor reorders too.
    """

    def __init__(self, spec: Sequence[int]) -> None:
        self.spec = tuple(int(v) for v in spec)
        self._xy = np.arange(2)
        if len(self.spec) != 5:
            raise ValueError(f"an input order is 5 integers (targets start, count, velocities start, peers start, "
                             f"count), got {self.spec}")

    @classmethod
    def from_layout(cls, layout: Sequence[tuple[str, int]]) -> EgocentricOrder:
        """The order for an observation layout with ``target_relative_positions`` (B, C); ValueError otherwise."""
        starts = layout_blocks(layout)
        if "target_relative_positions" not in starts:
            raise ValueError("sorting inputs needs an observation layout with target_relative_positions "
                             f"(B, C); this one has {[name for name, _ in layout] or 'no layout'}")
        t0, tsize = starts["target_relative_positions"]
        v0 = starts.get("target_velocities", (-1, 0))[0]
        p0, psize = starts.get("other_robot_relative_positions", (-1, 0))
        return cls((t0, tsize // 2, v0, p0, psize // 2))

    def as_tensor(self) -> torch.Tensor:
        return torch.tensor(self.spec, dtype=torch.int64)

    def _place(self, x: np.ndarray, index: np.ndarray, start: int, count: int, follower: int = -1) -> None:
        """Write into ``index`` [B, D] the columns that put ``count`` (x, y) pairs at ``start`` in order of length."""
        pairs = x[:, start:start + 2 * count].reshape(-1, count, 2)
        key = pairs[..., 0] * pairs[..., 0] + pairs[..., 1] * pairs[..., 1]
        columns = (2 * np.argsort(key, axis=1, kind="stable")[..., None] + self._xy).reshape(-1, 2 * count)
        index[:, start:start + 2 * count] = start + columns
        if follower >= 0:
            index[:, follower:follower + 2 * count] = follower + columns

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Reordered copy of ``obs`` [..., D] (float32): one gather through a per-row column index."""
        x = np.asarray(obs, dtype=np.float32)
        shape = x.shape
        x = x.reshape(-1, shape[-1])
        index = np.broadcast_to(np.arange(shape[-1]), x.shape).copy()
        t0, targets, v0, p0, peers = self.spec
        if targets > 1:
            self._place(x, index, t0, targets, v0)
        if p0 >= 0 and peers > 1:
            self._place(x, index, p0, peers)
        return np.take_along_axis(x, index, axis=1).reshape(shape)


MAX_ASSIGNMENTS = 5040  # 7 robots on 7 targets: a brute-force assignment stays cheap per step


class HoldTerm:
    """``tdec reference``'s PD law ``kp (T - A) + kd (v_T - v)`` towards one target of the observing robot,
    clipped to [-1, 1], when that target is within ``radius`` (zero elsewhere): a residual policy's base term.

    Issue 23's C measurement: the learners reach every target but slip off them, and swapping the pick's action
    for this hold within 0.15 m lifts its success from 58.7 % to 74.6 % at test time. A residual mappo policy acts
    with ``clip(tanh(mlp(x)) + hold(obs), -1, 1)``: it learns on top of the hold, and can still push the robot
    away from it.

    The target is the nearest one (least float32 ``dx*dx + dy*dy``, first on ties, as in
    :class:`EgocentricOrder`), or, given the peers' block, the robot's target in the least-total-distance
    assignment of robots to targets that ``tdec reference`` solves, rebuilt from this robot's observation alone:
    two robots near one target no longer both hold on it. The assignment is a brute-force minimum over every
    assignment (24 on C's 4 robots and targets), ties to the first, so every machine picks alike (not
    ``reference.assignment``'s Hungarian solve, which takes one observation at a time: the PPO update evaluates the
    hold on whole batches, and a test holds the two to the same actions along C episodes); a robot left
    without a target (more robots than targets) is not held. With a radius beyond the arena the hold is
    ``tdec reference``'s assign-and-steer controller, and the policy learns a residual on it.

    ``spec``: start of the target relative positions, number of targets, start of the target velocities (-1:
    none, v_T = 0), start of the robot's own velocity, radius, kp, kd; for the assigned target also the start
    of the peers' relative positions and their number (9 numbers). Stored as the float64 tensor ``hold_term``
    in an :class:`Actor`'s state dict, so a deployed actor holds too.
    """

    def __init__(self, spec: Sequence[float]) -> None:
        if len(spec) not in (7, 9):
            raise ValueError(f"a hold term is 7 numbers (targets start, count, velocities start, own velocity "
                             f"start, radius, kp, kd), or 9 with the peers' start and count, got {list(spec)}")
        t0, count, v0, own = (int(v) for v in spec[:4])
        if count < 1 or t0 < 0 or own < 0 or float(spec[4]) <= 0:
            raise ValueError(f"a hold term needs targets, an own velocity and a positive radius, got {list(spec)}")
        peers = (int(spec[7]), int(spec[8])) if len(spec) == 9 else ()
        if peers and (peers[0] < 0 or peers[1] < 0):
            raise ValueError(f"an assigned hold needs the peers' block, got {list(spec)}")
        self.spec = (t0, count, v0, own, float(spec[4]), float(spec[5]), float(spec[6]), *peers)
        self._assignments = _assignments(peers[1] + 1, count) if peers else None

    @classmethod
    def from_layout(cls, layout: Sequence[tuple[str, int]], radius: float, kp: float, kd: float,
                    assigned: bool = False) -> HoldTerm:
        """The hold for an observation layout with ``target_relative_positions`` and ``own_velocity`` (B, C),
        and ``other_robot_relative_positions`` if ``assigned``."""
        starts = layout_blocks(layout)
        needed = ["target_relative_positions", "own_velocity", *(["other_robot_relative_positions"] * assigned)]
        if any(name not in starts for name in needed):
            raise ValueError(f"a hold needs an observation layout with {' and '.join(needed)} "
                             f"(B, C); this one has {[name for name, _ in layout] or 'no layout'}")
        t0, tsize = starts["target_relative_positions"]
        peers = starts["other_robot_relative_positions"] if assigned else None
        return cls((t0, tsize // 2, starts.get("target_velocities", (-1, 0))[0], starts["own_velocity"][0],
                    radius, kp, kd, *(() if peers is None else (peers[0], peers[1] // 2))))

    @property
    def assigned(self) -> bool:
        return self._assignments is not None

    @property
    def assignments(self) -> np.ndarray | None:
        """Every assignment it minimises over [P, robots] (each robot's target, -1 for none; this robot first):
        what an export repeats in its graph."""
        return self._assignments

    def as_tensor(self) -> torch.Tensor:
        return torch.tensor(self.spec, dtype=torch.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The hold action [..., 2] (float32) for observations [..., D]."""
        force, within = self.parts(obs)
        return np.where(within[..., None], force, 0.0).astype(np.float32)

    def parts(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The clipped PD force towards the robot's target [..., 2] (float64) and whether that target is within
        the radius [...] (False for a robot that the assignment leaves without one)."""
        x = np.asarray(obs, dtype=np.float32)
        t0, count, v0, own, radius, kp, kd = self.spec[:7]
        pairs = x[..., t0:t0 + 2 * count].reshape(*x.shape[:-1], count, 2)
        key = pairs[..., 0] * pairs[..., 0] + pairs[..., 1] * pairs[..., 1]
        if self._assignments is None:
            chosen = key.argmin(-1)[..., None]
            has_target = np.ones(x.shape[:-1], bool)
        else:
            chosen = self._assigned_target(x, pairs)[..., None]
            has_target = chosen[..., 0] >= 0
            chosen = np.maximum(chosen, 0)
        offset = np.take_along_axis(pairs, chosen[..., None], axis=-2)[..., 0, :].astype(np.float64)
        target_velocity = 0.0
        if v0 >= 0:
            velocities = x[..., v0:v0 + 2 * count].reshape(*x.shape[:-1], count, 2)
            target_velocity = np.take_along_axis(velocities, chosen[..., None], axis=-2)[..., 0, :]
        force = kp * offset + kd * (target_velocity - x[..., own:own + 2].astype(np.float64))
        within = has_target & (np.take_along_axis(key, chosen, axis=-1)[..., 0]
                               < np.float32(radius) * np.float32(radius))
        return np.clip(force, -1.0, 1.0), within

    def _assigned_target(self, x: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """The observing robot's target index [...] (-1: none) in the least-total-distance assignment."""
        p0, peers = self.spec[7], self.spec[8]
        others = x[..., p0:p0 + 2 * peers].reshape(*x.shape[:-1], peers, 2).astype(np.float64)
        robots = np.concatenate([np.zeros((*x.shape[:-1], 1, 2)), others], axis=-2)  # this robot first
        gap = robots[..., :, None, :] - targets.astype(np.float64)[..., None, :, :]  # [..., robots, targets, 2]
        cost = np.sqrt(gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1])
        table = self._assignments  # [P, robots]: each assignment's target per robot, -1 for none
        total = np.zeros((*x.shape[:-1], len(table)))
        for i in range(table.shape[1]):  # robot by robot, so the sums round alike everywhere
            column = table[:, i]
            picked = np.take(cost[..., i, :], np.maximum(column, 0), axis=-1)
            total = total + np.where(column >= 0, picked, 0.0)
        return table[total.argmin(-1), 0]


def _assignments(robots: int, targets: int) -> np.ndarray:
    """Every one-to-one assignment of robots to targets [P, robots] (-1: the robot gets none), in a fixed order."""
    count = math.perm(max(robots, targets), min(robots, targets))
    if count > MAX_ASSIGNMENTS:
        raise ValueError(f"an assigned hold enumerates every assignment: {robots} robots and {targets} targets make "
                         f"{count}, over {MAX_ASSIGNMENTS}; hold the nearest target instead")
    if robots <= targets:
        return np.array(list(itertools.permutations(range(targets), robots)), dtype=np.int64)
    rows = []
    for chosen in itertools.permutations(range(robots), targets):  # the robot of each target
        row = np.full(robots, -1, np.int64)
        row[list(chosen)] = np.arange(targets)
        rows.append(row)
    return np.array(rows)


class Actor(nn.Module):
    """One robot's deterministic policy pi_i(s_i): 2 ReLU hidden layers, tanh output in [-1, 1].

    With ``input_order`` the observation is first put in that :class:`EgocentricOrder` (mappo's policies);
    with ``hold`` the action is ``clip(tanh(...) + hold(obs), -1, 1)`` (a residual mappo policy, :class:`HoldTerm`).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (64, 64),
                 input_order: EgocentricOrder | None = None, hold: HoldTerm | None = None) -> None:
        super().__init__()
        self.order = input_order
        if input_order is not None:
            self.register_buffer("input_order", input_order.as_tensor())
        self.hold = hold
        if hold is not None:
            self.register_buffer("hold_term", hold.as_tensor())
        sizes = [obs_dim, *hidden_sizes, act_dim]
        modules: list[nn.Module] = []
        for j, (a, b) in enumerate(itertools.pairwise(sizes)):
            modules.append(nn.Linear(a, b))
            modules.append(nn.ReLU() if j < len(sizes) - 2 else nn.Tanh())
        self.layers = nn.Sequential(*modules)
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        linears = [m for m in self.layers if isinstance(m, nn.Linear)]
        # [in, out] views (transposes of nn.Linear's [out, in]), the layout actor_forward_numpy takes.
        self._numpy_layers = numpy_views([(m.weight.t(), m.bias) for m in linears])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs if self.order is None else torch.from_numpy(self.order(obs.detach().numpy()))
        out = self.layers(x)
        if self.hold is not None:
            out = (out + torch.from_numpy(self.hold(obs.detach().numpy()))).clamp(-1.0, 1.0)
        return out

    def act(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        """Action [act_dim] for one observation, computed in numpy on zero-copy views of the weights.

        An agent acts once per lockstep step, after idling: torch's dispatch for six tiny ops took
        ~200 us there (cold caches), numpy ~20 us. The views alias the parameters, which
        ``load_state_dict`` overwrites in place, so they always hold the current weights.
        """
        raw = np.asarray(obs, np.float32).reshape(self.obs_dim)
        x = raw if self.order is None else self.order(raw)
        out = actor_forward_numpy(self._numpy_layers, x)
        return out if self.hold is None else np.clip(out + self.hold(raw), -1.0, 1.0)


def actor_state_dict(ensemble: EnsembleMLP, member: int) -> dict[str, torch.Tensor]:
    """Member ``member`` of an actor ensemble as the state dict of an equivalent :class:`Actor`.

    ``nn.Linear`` stores weight as [out, in]; the ensemble stores [in, out], hence the transpose.
    The tensors are fresh contiguous copies, safe to publish while training continues.
    """
    out: dict[str, torch.Tensor] = {}
    for j, layer in enumerate(ensemble.layers):
        out[f"layers.{2 * j}.weight"] = layer.weight[member].detach().t().contiguous().clone()
        out[f"layers.{2 * j}.bias"] = layer.bias[member, 0].detach().clone()
    return out


def load_actor_member(ensemble: EnsembleMLP, member: int, state: dict[str, torch.Tensor]) -> None:
    """Inverse of :func:`actor_state_dict`: write an :class:`Actor` state dict into member ``member``."""
    with torch.no_grad():
        for j, layer in enumerate(ensemble.layers):
            weight, bias = state[f"layers.{2 * j}.weight"], state[f"layers.{2 * j}.bias"]
            if weight.t().shape != layer.weight[member].shape or bias.shape != layer.bias[member, 0].shape:
                raise ValueError(f"actor layer {j} of shape {tuple(weight.shape)} does not fit this ensemble")
            layer.weight[member].copy_(weight.t())
            layer.bias[member, 0].copy_(bias)


def actor_from_state_dict(state: dict[str, torch.Tensor]) -> Actor:
    """Build an :class:`Actor` whose architecture is read off the tensor shapes, and load it."""
    weights = sorted(
        (k for k in state if k.startswith("layers.") and k.endswith(".weight")),
        key=lambda k: int(k.split(".")[1]),
    )
    if not weights:
        raise ValueError("not an Actor state dict: no layers.<j>.weight tensors")
    shapes = [tuple(state[k].shape) for k in weights]
    obs_dim, act_dim = shapes[0][1], shapes[-1][0]
    order = EgocentricOrder(state["input_order"].tolist()) if "input_order" in state else None
    hold = HoldTerm(state["hold_term"].tolist()) if "hold_term" in state else None
    actor = Actor(obs_dim, act_dim, [s[0] for s in shapes[:-1]], input_order=order, hold=hold)
    actor.load_state_dict(state)
    return actor.eval()


def load_actor(checkpoint: str | Path, robot_id: int) -> Actor:
    """The trained :class:`Actor` of robot ``robot_id`` (1-based) from a tdec checkpoint.

    ``checkpoint`` is a checkpoint file or a run directory holding ``checkpoint.pt``; only
    actor-critic checkpoints (madpg, madpg_tdec) carry actors.
    """
    from tdec_policy.core.checkpoint import check_run_file, load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    check_run_file(ckpt, checkpoint)
    actors = ckpt.get("actors")
    if not actors:
        raise ValueError(f"{checkpoint}: algorithm {ckpt['meta'].get('algo')!r} has no actor networks")
    if "entity_actor" in actors[0]:  # without importing entity_nets, which imports this module
        raise ValueError(f"{checkpoint}: an {ckpt['meta'].get('algo')} model serves teams of any size: load it with "
                         "tdec_policy.core.entity_nets.load_team_actor(checkpoint, layout)")
    if not 1 <= robot_id <= len(actors):
        raise ValueError(f"robot_id {robot_id} out of range 1..{len(actors)}")
    return actor_from_state_dict(actors[robot_id - 1])
