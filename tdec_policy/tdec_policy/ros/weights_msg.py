"""Actor weights <-> ``tdec_msgs/ActorWeights``: the one place that packs and validates them.

The trainer packs each robot's :class:`~tdec_policy.core.nets.Actor` state dict; an agent unpacks
what it receives and refuses anything it cannot trust -- a wrong architecture, a tensor whose
data does not fill its shape, a non-finite value, an input order or a hold term that does not fit
the observation, a policy std that is not positive, or a version that does not increase -- so a bad
message can never replace a working policy.
"""

from __future__ import annotations

import numpy as np
import torch

from tdec_msgs.msg import ActorWeights, Tensor
from tdec_policy.core.nets import Actor, EgocentricOrder, HoldTerm
from tdec_sim.ros.plumbing import as_numpy, to_field


class WeightsRejected(ValueError):
    """Raised with the reason when received weights must not be used."""


def pack_actor(state: dict[str, torch.Tensor], robot_id: int, version: int, algo: str,
               exploration_sigma: float, action_std: np.ndarray | None = None) -> ActorWeights:
    """An ActorWeights message carrying ``state`` (an Actor state dict) as row-major float32 tensors.

    The state's ``input_order`` buffer goes into the message's ``input_order``; ``action_std`` (on-policy
    learners: the policy's Gaussian std per action element) into ``action_std``. A residual policy's
    ``hold_term`` travels as a tensor of that name (its integers and gains are exact in float32).
    """
    weights = [k for k in state if k.endswith(".weight")]
    msg = ActorWeights(robot_id=robot_id, version=version, algo=algo,
                       exploration_sigma=float(exploration_sigma))
    msg.obs_dim = int(state[weights[0]].shape[1])
    msg.act_dim = int(state[weights[-1]].shape[0])
    msg.hidden_sizes = [int(state[k].shape[0]) for k in weights[:-1]]
    if action_std is not None:
        msg.action_std = to_field(np.asarray(action_std, np.float32))
    for name, tensor in state.items():
        if name == "input_order":
            msg.input_order = [int(v) for v in tensor.tolist()]
            continue
        values = tensor.detach().to(torch.float32).contiguous().numpy()
        msg.tensors.append(Tensor(name=name, shape=list(values.shape), data=to_field(values)))
    return msg


def action_std_of(msg: ActorWeights) -> np.ndarray | None:
    """The message's policy std [act_dim] (float32), None when it has none; WeightsRejected when unusable."""
    std = as_numpy(msg.action_std)
    if std.size == 0:
        return None
    if std.shape != (msg.act_dim,) or not np.isfinite(std).all() or (std <= 0).any():
        raise WeightsRejected(f"action_std {std.tolist()} is not {msg.act_dim} positive finite values")
    return std.astype(np.float32)


def _input_order(msg: ActorWeights) -> EgocentricOrder | None:
    """The actor's input order, checked to lie inside the observation (WeightsRejected otherwise)."""
    spec = [int(v) for v in msg.input_order]
    if not spec:
        return None
    try:
        order = EgocentricOrder(spec)
    except ValueError as err:
        raise WeightsRejected(f"input_order: {err}") from None
    t0, targets, v0, p0, peers = order.spec
    blocks = [(t0, targets), *([(v0, targets)] if v0 >= 0 else []), *([(p0, peers)] if p0 >= 0 else [])]
    if targets < 1 or peers < 0 or any(start < 0 or start + 2 * count > msg.obs_dim for start, count in blocks):
        raise WeightsRejected(f"input_order {spec} does not fit an observation of {msg.obs_dim} values")
    return order


def _hold_term(msg: ActorWeights) -> HoldTerm | None:
    """The actor's hold term (a ``hold_term`` tensor), checked to lie inside the observation."""
    tensors = [t for t in msg.tensors if t.name == "hold_term"]
    if not tensors:
        return None
    values = as_numpy(tensors[0].data).astype(np.float64)
    integers = np.concatenate([values[:4], values[7:]])
    if values.shape not in ((7,), (9,)) or not np.isfinite(values).all() or (integers != np.round(integers)).any():
        raise WeightsRejected(f"hold_term {values.tolist()} is not 7 or 9 finite numbers, all but the 5th to 7th "
                              "integers")
    try:
        hold = HoldTerm(values.tolist())
    except ValueError as err:
        raise WeightsRejected(f"hold_term: {err}") from None
    t0, count, v0, own = hold.spec[:4]
    blocks = [(t0, count), (own, 1), *([(v0, count)] if v0 >= 0 else [])]
    if hold.assigned:
        blocks.append((hold.spec[7], hold.spec[8]))
    if any(start + 2 * n > msg.obs_dim for start, n in blocks):
        raise WeightsRejected(f"hold_term {values.tolist()} does not fit an observation of {msg.obs_dim} values")
    return hold


def unpack_actor(msg: ActorWeights, robot_id: int, current_version: int | None,
                 expected: Actor | None) -> Actor:
    """A ready Actor built from ``msg``, or :class:`WeightsRejected` saying why it is unusable.

    ``expected`` is the policy in use (its architecture and input order must be kept),
    ``current_version`` its version (the new one must be greater).
    """
    if msg.robot_id != robot_id:
        raise WeightsRejected(f"weights are for robot {msg.robot_id}, not {robot_id}")
    if current_version is not None and msg.version <= current_version:
        raise WeightsRejected(f"version {msg.version} does not increase on {current_version}")
    if not msg.hidden_sizes or min(msg.obs_dim, msg.act_dim, *msg.hidden_sizes) < 1:
        raise WeightsRejected(f"invalid architecture obs {msg.obs_dim} act {msg.act_dim} hidden {msg.hidden_sizes}")
    action_std_of(msg)
    actor = Actor(msg.obs_dim, msg.act_dim, list(msg.hidden_sizes), input_order=_input_order(msg),
                  hold=_hold_term(msg))
    if expected is not None and (expected.obs_dim, expected.act_dim, expected.hidden_sizes) != (
            actor.obs_dim, actor.act_dim, actor.hidden_sizes):
        raise WeightsRejected(
            f"architecture {(actor.obs_dim, actor.act_dim, actor.hidden_sizes)} differs from the policy in use "
            f"{(expected.obs_dim, expected.act_dim, expected.hidden_sizes)}")
    if expected is not None and _spec(expected) != _spec(actor):
        raise WeightsRejected(f"input order {_spec(actor)} differs from the policy in use's {_spec(expected)}")
    if expected is not None and _hold_spec(expected) != _hold_spec(actor):
        raise WeightsRejected(f"hold term {_hold_spec(actor)} differs from the policy in use's {_hold_spec(expected)}")
    wanted = {name: tuple(t.shape) for name, t in actor.state_dict().items() if name != "input_order"}
    received = {t.name: t for t in msg.tensors}
    if set(received) != set(wanted) or len(received) != len(msg.tensors):
        raise WeightsRejected(f"tensor names {sorted(received)} do not match {sorted(wanted)}")
    state = {}
    for name, shape in wanted.items():
        tensor = received[name]
        if tuple(tensor.shape) != shape:
            raise WeightsRejected(f"{name} has shape {tuple(tensor.shape)}, expected {shape}")
        values = as_numpy(tensor.data)
        if values.size != int(np.prod(shape)):
            raise WeightsRejected(f"{name} carries {values.size} values for shape {shape}")
        if not np.isfinite(values).all():
            raise WeightsRejected(f"{name} contains NaN or infinite values")
        state[name] = torch.from_numpy(values.copy()).reshape(shape)
    if actor.order is not None:
        state["input_order"] = actor.order.as_tensor()
    if actor.hold is not None:
        state["hold_term"] = actor.hold.as_tensor()
    actor.load_state_dict(state)
    return actor.eval()


def _spec(actor: Actor) -> tuple[int, ...] | None:
    return None if actor.order is None else actor.order.spec


def _hold_spec(actor: Actor) -> tuple[float, ...] | None:
    return None if actor.hold is None else actor.hold.spec
