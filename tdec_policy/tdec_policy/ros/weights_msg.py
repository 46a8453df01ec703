"""Actor weights <-> ``tdec_msgs/ActorWeights``: the one place that packs and validates them.

The trainer packs each robot's :class:`~tdec_policy.core.nets.Actor` state dict; an agent unpacks
what it receives and refuses anything it cannot trust -- a wrong architecture, a tensor whose
data does not fill its shape, a non-finite value, or a version that does not increase -- so a
bad message can never replace a working policy.
"""

from __future__ import annotations

import numpy as np
import torch

from tdec_msgs.msg import ActorWeights, Tensor
from tdec_policy.core.nets import Actor
from tdec_sim.ros.plumbing import as_numpy, to_field


class WeightsRejected(ValueError):
    """Raised with the reason when received weights must not be used."""


def pack_actor(state: dict[str, torch.Tensor], robot_id: int, version: int, algo: str,
               exploration_sigma: float) -> ActorWeights:
    """An ActorWeights message carrying ``state`` (an Actor state dict) as row-major float32 tensors."""
    weights = [k for k in state if k.endswith(".weight")]
    msg = ActorWeights(robot_id=robot_id, version=version, algo=algo,
                       exploration_sigma=float(exploration_sigma))
    msg.obs_dim = int(state[weights[0]].shape[1])
    msg.act_dim = int(state[weights[-1]].shape[0])
    msg.hidden_sizes = [int(state[k].shape[0]) for k in weights[:-1]]
    for name, tensor in state.items():
        values = tensor.detach().to(torch.float32).contiguous().numpy()
        msg.tensors.append(Tensor(name=name, shape=list(values.shape), data=to_field(values)))
    return msg


def unpack_actor(msg: ActorWeights, robot_id: int, current_version: int | None,
                 expected: Actor | None) -> Actor:
    """A ready Actor built from ``msg``, or :class:`WeightsRejected` saying why it is unusable.

    ``expected`` is the policy in use (its architecture must be kept), ``current_version`` its
    version (the new one must be greater).
    """
    if msg.robot_id != robot_id:
        raise WeightsRejected(f"weights are for robot {msg.robot_id}, not {robot_id}")
    if current_version is not None and msg.version <= current_version:
        raise WeightsRejected(f"version {msg.version} does not increase on {current_version}")
    if not msg.hidden_sizes or min(msg.obs_dim, msg.act_dim, *msg.hidden_sizes) < 1:
        raise WeightsRejected(f"invalid architecture obs {msg.obs_dim} act {msg.act_dim} hidden {msg.hidden_sizes}")
    actor = Actor(msg.obs_dim, msg.act_dim, list(msg.hidden_sizes))
    if expected is not None and (expected.obs_dim, expected.act_dim, expected.hidden_sizes) != (
            actor.obs_dim, actor.act_dim, actor.hidden_sizes):
        raise WeightsRejected(
            f"architecture {(actor.obs_dim, actor.act_dim, actor.hidden_sizes)} differs from the policy in use "
            f"{(expected.obs_dim, expected.act_dim, expected.hidden_sizes)}")
    wanted = {name: tuple(t.shape) for name, t in actor.state_dict().items()}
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
    actor.load_state_dict(state)
    return actor.eval()
