"""`tdec export`: a checkpoint's actors as one ONNX model and a JSON sidecar, for a robot stack without Python.

A C++ controller (a ros2_control controller, a nav2 controller plugin, an embedded board) loads the
``.onnx`` file with onnxruntime (or TensorRT, OpenVINO) and feeds it what the ``deploy`` node feeds the
numpy forward: the robot's observation, in the layout the sidecar lists, and its robot id. Everything
the actor does to that observation is inside the graph -- the observation normaliser (folded into the
first layer at training, :meth:`~tdec_policy.core.algos.ppo.MAPPO.export_actors`), the
:class:`~tdec_policy.core.nets.EgocentricOrder` of its inputs and the residual's
:class:`~tdec_policy.core.nets.HoldTerm` -- so the stack writes no tdec code but the observation.

Graph: inputs ``observation`` float32 [batch, D] and ``robot_id`` int64 [batch] (1..N, as ``--id N``),
output ``action`` float32 [batch, A] in [-1, 1]. Every robot's actor is in the one file (their weights
stacked and gathered by ``robot_id``), so one export serves a fleet. The graph repeats the numpy
forward's comparisons operation for operation (float32 distance keys, stable orders, the float64
assignment costs summed robot by robot), so a discrete choice -- an order, an assignment, the hold's
radius -- falls alike; only the matrix products' summation order differs (:func:`check_onnx`
measures it).

One exporter per actor type (:data:`EXPORTERS`): the first whose ``accepts`` takes the checkpoint's
actor state dicts builds the graph, and a new actor type adds its own (``accepts``, ``build``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tdec_policy.core.checkpoint import CheckpointError, check_run_file, load_checkpoint, resolve
from tdec_policy.core.errors import UserError
from tdec_policy.core.nets import (
    TANH_CLAMP,
    TANH_DENOMINATOR,
    TANH_NUMERATOR,
    Actor,
    EgocentricOrder,
    HoldTerm,
    actor_from_state_dict,
)
from tdec_policy.core.rollout import env_factory
from tdec_policy.core.seeds import TEST_SEED_BASE

ONNX_OPSET = 17  # onnxruntime >= 1.11, TensorRT >= 8.5, OpenVINO >= 2022.3
SIDECAR_FORMAT = "tdec-onnx-policy"
SIDECAR_VERSION = 1
TOLERANCE = 1e-5  # |onnx - numpy| per action component that an export must stay within
SETTINGS = ("scenario", "env", "num_agents", "max_steps", "env_kwargs", "train_env_kwargs")


class ExportError(UserError, ValueError):
    """A checkpoint that cannot be exported (no actors, an actor type no exporter takes), or an export that
    does not reproduce its actor."""


class _Graph:
    """A small builder of ONNX nodes with unique names (``op`` returns the output's name)."""

    def __init__(self) -> None:
        from onnx import helper, numpy_helper

        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes: list = []
        self.initializers: list = []
        self._count = 0

    def _name(self, hint: str) -> str:
        self._count += 1
        return f"{hint}_{self._count}"

    def const(self, value: Any, dtype: Any, hint: str = "c") -> str:
        name = self._name(hint)
        self.initializers.append(self.numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, outputs: int = 1, **attrs: Any) -> Any:
        names = [self._name(op_type.lower()) for _ in range(outputs)]
        self.nodes.append(self.helper.make_node(op_type, list(inputs), names, **attrs))
        return names[0] if outputs == 1 else names

    def cols(self, x: str, start: int, size: int) -> str:
        """Columns ``start:start + size`` of a [batch, D] tensor."""
        return self.op("Slice", x, self.const([start], np.int64), self.const([start + size], np.int64),
                       self.const([1], np.int64))

    def pairs(self, x: str, start: int, count: int) -> str:
        """``count`` (x, y) pairs from column ``start`` as [batch, count, 2]."""
        return self.op("Reshape", self.cols(x, start, 2 * count), self.const([-1, count, 2], np.int64))

    def squared_lengths(self, pairs: str) -> str:
        """float32 ``px*px + py*py`` per pair [batch, count]: the key EgocentricOrder and HoldTerm compare."""
        axis2 = self.const([2], np.int64)
        px = self.op("Slice", pairs, self.const([0], np.int64), self.const([1], np.int64), axis2)
        py = self.op("Slice", pairs, self.const([1], np.int64), self.const([2], np.int64), axis2)
        return self.op("Squeeze", self.op("Add", self.op("Mul", px, px), self.op("Mul", py, py)), axis2)

    def batch_zeros(self, x: str, tail: Sequence[int], dtype: Any) -> str:
        """Zeros [batch, *tail] of ``dtype``, batch taken from ``x``."""
        batch = self.op("Slice", self.op("Shape", x), self.const([0], np.int64), self.const([1], np.int64))
        return self.op("ConstantOfShape", self.op("Concat", batch, self.const(list(tail), np.int64), axis=0),
                       value=self.numpy_helper.from_array(np.zeros(1, dtype)))

    def pair_columns(self, order: str, start: int) -> str:
        """The columns [batch, 2 * count] that put a block's pairs in ``order`` [batch, count]."""
        twice = self.op("Mul", self.op("Unsqueeze", order, self.const([2], np.int64)), self.const(2, np.int64))
        columns = self.op("Add", twice, self.const([[[start, start + 1]]], np.int64))
        return self.op("Reshape", columns, self.const([0, -1], np.int64))


def _egocentric(g: _Graph, x: str, order: EgocentricOrder, obs_dim: int) -> str:
    """``EgocentricOrder`` in the graph: one GatherElements through a per-row column index."""
    t0, targets, v0, p0, peers = order.spec
    blocks: list[tuple[int, int, str]] = []  # (start, width, column index [batch, width])

    def place(start: int, count: int, follower: int = -1) -> None:
        key = g.squared_lengths(g.pairs(x, start, count))
        # TopK keeps the lower index first among equal keys: numpy's stable argsort.
        _, ranked = g.op("TopK", key, g.const([count], np.int64), outputs=2, axis=1, largest=0, sorted=1)
        blocks.append((start, 2 * count, g.pair_columns(ranked, start)))
        if follower >= 0:
            blocks.append((follower, 2 * count, g.pair_columns(ranked, follower)))

    if targets > 1:
        place(t0, targets, v0)
    if p0 >= 0 and peers > 1:
        place(p0, peers)
    if not blocks:
        return x
    zeros = g.batch_zeros(x, [1], np.int64)
    pieces, at = [], 0
    for start, width, columns in sorted(blocks):
        if start > at:  # columns left in place: their own index
            pieces.append(g.op("Add", zeros, g.const([np.arange(at, start)], np.int64)))
        pieces.append(columns)
        at = start + width
    if at < obs_dim:
        pieces.append(g.op("Add", zeros, g.const([np.arange(at, obs_dim)], np.int64)))
    return g.op("GatherElements", x, g.op("Concat", *pieces, axis=1), axis=1)


def _hold(g: _Graph, x: str, hold: HoldTerm) -> str:
    """``HoldTerm`` in the graph [batch, 2] float32, in its own precisions (float32 keys, float64 force)."""
    t0, count, v0, own, radius, kp, kd = hold.spec[:7]
    pairs = g.pairs(x, t0, count)
    key = g.squared_lengths(pairs)
    if not hold.assigned:
        chosen = g.op("ArgMin", key, axis=1, keepdims=1, select_last_index=0)  # [batch, 1], first on ties
        has_target = None
    else:
        p0, peers = hold.spec[7], hold.spec[8]
        others = g.op("Cast", g.pairs(x, p0, peers), to=11)  # float64
        robots = g.op("Concat", g.batch_zeros(x, [1, 2], np.float64), others, axis=1)  # [batch, R, 2], this robot first
        gap = g.op("Sub", g.op("Unsqueeze", robots, g.const([2], np.int64)),
                   g.op("Unsqueeze", g.op("Cast", pairs, to=11), g.const([1], np.int64)))  # [batch, R, T, 2]
        axis3 = g.const([3], np.int64)
        gx = g.op("Slice", gap, g.const([0], np.int64), g.const([1], np.int64), axis3)
        gy = g.op("Slice", gap, g.const([1], np.int64), g.const([2], np.int64), axis3)
        cost = g.op("Squeeze", g.op("Sqrt", g.op("Add", g.op("Mul", gx, gx), g.op("Mul", gy, gy))), axis3)
        table = hold.assignments  # [P, R]: each assignment's target per robot, -1 for none
        total = None
        for i in range(table.shape[1]):  # robot by robot, as HoldTerm sums them
            column = table[:, i]
            picked = g.op("Gather", g.op("Gather", cost, g.const(i, np.int64), axis=1),
                          g.const(np.maximum(column, 0), np.int64), axis=1)  # [batch, P]
            term = g.op("Where", g.const(column >= 0, np.bool_), picked, g.const(0.0, np.float64))
            total = term if total is None else g.op("Add", total, term)
        best = g.op("ArgMin", total, axis=1, keepdims=1, select_last_index=0)  # [batch, 1]
        target = g.op("Gather", g.const(table[:, 0], np.int64), best)  # [batch, 1]; -1: none
        has_target = g.op("GreaterOrEqual", target, g.const(0, np.int64))
        chosen = g.op("Where", has_target, target, g.const(0, np.int64))

    def chosen_pair(start: int) -> str:
        return g.op("GatherElements", x, g.pair_columns(chosen, start), axis=1)  # [batch, 2] float32

    offset = g.op("Cast", chosen_pair(t0), to=11)
    target_velocity = g.op("Cast", chosen_pair(v0), to=11) if v0 >= 0 else g.const(0.0, np.float64)
    own_velocity = g.op("Cast", g.cols(x, own, 2), to=11)
    force = g.op("Add", g.op("Mul", g.const(kp, np.float64), offset),
                 g.op("Mul", g.const(kd, np.float64), g.op("Sub", target_velocity, own_velocity)))
    force = g.op("Clip", force, g.const(-1.0, np.float64), g.const(1.0, np.float64))
    radius2 = np.float32(radius) * np.float32(radius)
    within = g.op("Less", g.op("GatherElements", key, chosen, axis=1), g.const(radius2, np.float32))
    if has_target is not None:
        within = g.op("And", within, has_target)
    return g.op("Cast", g.op("Where", within, force, g.const(0.0, np.float64)), to=1)  # float32


def _matmul_fixed_order(g: _Graph, h: str, weight: str, size: int) -> str:
    """:func:`~tdec_policy.core.nets.matmul_fixed_order` in the graph: h [batch, in] times a per-row weight
    [batch, in, out] as elementwise products summed by the same pairwise tree, so the sums round as numpy's do
    (a MatMul sums in its kernel's order: 2.4e-4 off on a madpg actor whose large terms cancel)."""
    terms = g.op("Mul", g.op("Unsqueeze", h, g.const([2], np.int64)), weight)  # [batch, in, out]
    axis1 = g.const([1], np.int64)

    def rows(lo: int, hi: int) -> str:
        return g.op("Slice", terms, g.const([lo], np.int64), g.const([hi], np.int64), axis1)

    n = size
    while n > 1:
        half = n // 2
        paired = g.op("Add", rows(0, half), rows(half, 2 * half))
        terms = g.op("Concat", paired, rows(2 * half, n), axis=1) if n % 2 else paired
        n = half + n % 2
    return g.op("Squeeze", terms, axis1)  # [batch, out]


def _tanh_fixed_order(g: _Graph, x: str) -> str:
    """:func:`~tdec_policy.core.nets.tanh_fixed_order` in the graph: the same clamp, polynomials and divide."""
    x = g.op("Clip", x, g.const(-TANH_CLAMP, np.float32), g.const(TANH_CLAMP, np.float32))
    x2 = g.op("Mul", x, x)

    def polynomial(coefficients: Sequence[np.float32]) -> str:
        value = g.op("Expand", g.const(coefficients[0], np.float32), g.op("Shape", x))
        for c in coefficients[1:]:
            value = g.op("Add", g.op("Mul", value, x2), g.const(c, np.float32))
        return value

    return g.op("Div", g.op("Mul", polynomial(TANH_NUMERATOR), x), polynomial(TANH_DENOMINATOR))


def build_mlp_actor(actors: Sequence[dict[str, torch.Tensor]]) -> tuple[Any, dict[str, Any]]:
    """The graph of tdec's :class:`~tdec_policy.core.nets.Actor` (an MLP, tanh output, optional input order and
    hold), every robot's weights stacked along a leading robot axis; and what it folded in, for the sidecar."""
    from onnx import TensorProto, helper

    models = [actor_from_state_dict(state) for state in actors]
    first = models[0]
    g = _Graph()
    obs = "observation"
    index = g.op("Sub", "robot_id", g.const(1, np.int64))  # [batch], 0-based
    h = obs if first.order is None else _egocentric(g, obs, first.order, first.obs_dim)
    layers = [[m for m in actor.layers if isinstance(m, torch.nn.Linear)] for actor in models]
    for j in range(len(layers[0])):
        weight = np.stack([layer[j].weight.detach().numpy().T for layer in layers])  # [N, in, out]
        bias = np.stack([layer[j].bias.detach().numpy() for layer in layers])  # [N, out]
        h = _matmul_fixed_order(g, h, g.op("Gather", g.const(weight, np.float32, "weight"), index, axis=0),
                                weight.shape[1])
        h = g.op("Add", h, g.op("Gather", g.const(bias, np.float32, "bias"), index, axis=0))
        if j < len(layers[0]) - 1:
            h = g.op("Relu", h)
    action = _tanh_fixed_order(g, h)
    if first.hold is not None:
        action = g.op("Clip", g.op("Add", action, _hold(g, obs, first.hold)), g.const(-1.0, np.float32),
                      g.const(1.0, np.float32))
    g.nodes.append(helper.make_node("Identity", [action], ["action"]))
    graph = helper.make_graph(
        g.nodes, "tdec_actor",
        [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", first.obs_dim]),
         helper.make_tensor_value_info("robot_id", TensorProto.INT64, ["batch"])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", first.act_dim])],
        g.initializers)
    folded = {"hidden_sizes": list(first.hidden_sizes),
              "input_order": None if first.order is None else list(first.order.spec),
              "hold_term": None if first.hold is None else list(first.hold.spec)}
    return graph, folded


@dataclass(frozen=True)
class ActorExporter:
    """How one type of actor becomes ONNX: which actor state dicts it takes, and the graph it builds from them."""

    name: str
    accepts: Callable[[dict[str, torch.Tensor]], bool]
    build: Callable[[Sequence[dict[str, torch.Tensor]]], tuple[Any, dict[str, Any]]]
    numpy_actor: Callable[[dict[str, torch.Tensor]], Actor]  # the forward the graph must reproduce


EXPORTERS: list[ActorExporter] = [
    ActorExporter("mlp", lambda state: "layers.0.weight" in state and all(
        k.startswith("layers.") or k in ("input_order", "hold_term") for k in state),
        build_mlp_actor, actor_from_state_dict),
]


def exporter_for(actors: Sequence[dict[str, torch.Tensor]]) -> ActorExporter:
    """The exporter of this checkpoint's actor type (every robot's actor must be of that type)."""
    for exporter in EXPORTERS:
        if all(exporter.accepts(state) for state in actors):
            return exporter
    raise ExportError(f"no exporter takes these actors (tensors {sorted(actors[0])}); exporters: "
                      f"{', '.join(e.name for e in EXPORTERS)}")


def checkpoint_actors(model: str | Path) -> tuple[dict[str, Any], list[dict[str, torch.Tensor]]]:
    """A checkpoint's metadata and its robots' actor state dicts; one line for a file without actors."""
    ckpt = load_checkpoint(model)
    check_run_file(ckpt, model)
    actors = ckpt.get("actors") or []
    if not actors:
        raise ExportError(f"{resolve(model)} is a {ckpt['meta'].get('algo')!r} model, which has no actor "
                          "networks to export (actor-critic and mappo learners have: madpg, madpg_tdec, mappo, "
                          "mappo_tdec)")
    return ckpt["meta"], actors


def scenario_env(meta: dict[str, Any]) -> Any:
    """The scenario a checkpoint was trained and is scored in (its ``env_kwargs``, not its training shaping)."""
    cfg = meta["train_config"]
    return env_factory(cfg["scenario"], cfg.get("env", ""), cfg.get("num_agents", 0), cfg.get("max_steps", 0),
                       cfg.get("env_kwargs", ""))()


def record_observations(meta: dict[str, Any], actors: Sequence[Actor], count: int,
                        seed_base: int = TEST_SEED_BASE) -> tuple[np.ndarray, np.ndarray]:
    """``count`` observations [count, D] and their robot ids [count] (1-based), from episodes the actors play
    in their scenario on seeds ``seed_base + j`` (each robot's observation at every step, in order)."""
    env = scenario_env(meta)
    rows: list[np.ndarray] = []
    ids: list[int] = []
    episode = 0
    while len(rows) < count:
        obs, _ = env.reset(seed=seed_base + episode)
        episode += 1
        while env.agents and len(rows) < count:
            for i, agent in enumerate(env.possible_agents):
                rows.append(np.asarray(obs[agent], np.float32))
                ids.append(i + 1)
            actions = {a: actors[i].act(obs[a]) for i, a in enumerate(env.possible_agents) if a in env.agents}
            obs, _, terminated, truncated, _ = env.step(actions)
            if all(terminated.values()) or all(truncated.values()):
                break
    return np.stack(rows[:count]), np.array(ids[:count], np.int64)


def check_onnx(onnx_path: str | Path, actors: Sequence[Actor], observations: np.ndarray,
               robot_ids: np.ndarray) -> float:
    """The largest |onnxruntime action - numpy action| over the observations (each with its robot's actor)."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = session.run(["action"], {"observation": observations, "robot_id": robot_ids})[0]
    want = np.stack([actors[r - 1].act(o) for o, r in zip(observations, robot_ids, strict=True)])
    return float(np.abs(got.astype(np.float64) - want).max())


def sidecar(meta: dict[str, Any], exporter: ActorExporter, folded: dict[str, Any], model: str | Path,
            onnx_path: Path) -> dict[str, Any]:
    """What a robot stack needs beside the graph: the observation layout, the action bounds and meaning, the
    dynamics its force actions were trained on, and the scenario settings."""
    cfg = meta["train_config"]
    env = scenario_env(meta)
    layout, start = [], 0
    for name, size in env.observation_layout():
        layout.append({"name": name, "start": start, "size": size})
        start += size
    spec = meta["spec"]
    algo_cfg = meta.get("algo_config", {})
    dynamics = getattr(env, "dynamics", None)
    normalised = meta["algo"].startswith("mappo") and bool(algo_cfg.get("ppo_obs_norm", True))
    return {
        "format": SIDECAR_FORMAT, "version": SIDECAR_VERSION, "onnx": onnx_path.name, "opset": ONNX_OPSET,
        "source": str(model), "algo": meta["algo"], "actor_type": exporter.name,
        "scenario_settings": {key: cfg.get(key, "") for key in SETTINGS},
        "robots": len(spec["agents"]), "task_names": list(meta["task_names"]),
        "inputs": {"observation": {"dtype": "float32", "shape": ["batch", start]},
                   "robot_id": {"dtype": "int64", "shape": ["batch"], "range": [1, len(spec["agents"])]}},
        "outputs": {"action": {"dtype": "float32", "shape": ["batch", spec["act_dim"]],
                               "low": list(spec["act_low"]), "high": list(spec["act_high"])}},
        "observation_layout": layout,
        "observation_frame": "every position and velocity in the one common (world) frame; relative blocks are "
                             "(other - own)",
        "action": "a force command per world axis, force = force_gain * action (the world clips it to [-1, 1]); "
                  "the velocity after one step is velocity_keep * v + velocity_gain * action",
        "dynamics": None if dynamics is None else {
            "force_gain": dynamics.force_gain, "mass": dynamics.mass, "damping": dynamics.damping,
            "dt": dynamics.dt, "substeps": dynamics.substeps, "velocity_keep": dynamics.keep,
            "velocity_gain": dynamics.gain},
        "folded_in": {"observation_normaliser": "folded into the first layer" if normalised else None, **folded},
    }


def sidecar_path(onnx_path: str | Path) -> Path:
    """The sidecar of ``policy.onnx``: ``policy.json`` beside it."""
    return Path(onnx_path).with_suffix(".json")


def export_onnx(model: str | Path, onnx_path: str | Path, check: int = 1000) -> dict[str, Any]:
    """Write ``model``'s actors as ``onnx_path`` and its sidecar; with ``check`` > 0, first hold the graph to the
    numpy forward on that many recorded observations (:data:`TOLERANCE`). Returns the sidecar."""
    import onnx

    meta, states = checkpoint_actors(model)
    exporter = exporter_for(states)
    graph, folded = exporter.build(states)
    onnx_model = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", ONNX_OPSET)],
                                        producer_name="tdec")
    onnx_model.ir_version = 8  # readable by onnxruntime >= 1.11
    onnx.checker.check_model(onnx_model, full_check=True)
    onnx_path = Path(onnx_path)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = onnx_path.with_name(f".{onnx_path.name}.tmp")
    onnx.save(onnx_model, tmp)
    info = sidecar(meta, exporter, folded, model, onnx_path)
    if check > 0:
        actors = [exporter.numpy_actor(state) for state in states]
        observations, robot_ids = record_observations(meta, actors, check)
        error = check_onnx(tmp, actors, observations, robot_ids)
        if not error <= TOLERANCE:
            tmp.unlink()
            raise ExportError(f"the ONNX actor differs from the numpy forward by {error:.3g} (> {TOLERANCE:g}) on "
                              f"{check} recorded observations; nothing written")
        info["check"] = {"observations": check, "seed_base": TEST_SEED_BASE, "max_abs_error": error,
                         "tolerance": TOLERANCE}
    tmp.replace(onnx_path)
    sidecar_path(onnx_path).write_text(json.dumps(info, indent=2) + "\n")
    return info


def read_sidecar(onnx_path: str | Path) -> dict[str, Any]:
    """The sidecar of an exported ``policy.onnx``; one line when it is missing or not tdec's."""
    path = sidecar_path(onnx_path)
    if not Path(onnx_path).is_file():
        raise CheckpointError(f"no ONNX model at {onnx_path}")
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{onnx_path} needs its sidecar {path.name} beside it (tdec export writes both): "
                              f"{exc}") from None
    if info.get("format") != SIDECAR_FORMAT:
        raise CheckpointError(f"{path} is not a tdec export sidecar (no format={SIDECAR_FORMAT!r})")
    return info


class OnnxActor:
    """One robot's actor from an exported ``policy.onnx``, run by onnxruntime: the deploy node's
    ``backend:=onnxruntime``, the path a robot's own stack takes, checked against the numpy forward."""

    def __init__(self, onnx_path: str | Path, robot_id: int) -> None:
        path = Path(onnx_path)
        if path.suffix != ".onnx":
            raise CheckpointError(f"{path} is not an ONNX export: write one with `tdec export {path} --onnx "
                                  "policy.onnx` (or run it with backend:=numpy)")
        self.info = read_sidecar(path)
        if not 1 <= robot_id <= self.info["robots"]:
            raise ValueError(f"robot_id {robot_id} out of range 1..{self.info['robots']} of the export")
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # one observation per call: a second thread would only spin
        try:
            self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's errors share no base class but Exception
            raise CheckpointError(f"{path} is not a model onnxruntime loads: {exc}") from None
        self.obs_dim = int(self.info["inputs"]["observation"]["shape"][1])
        self._robot = np.array([robot_id], np.int64)

    def act(self, obs: Sequence[float] | np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32).reshape(1, self.obs_dim)
        return self.session.run(["action"], {"observation": x, "robot_id": self._robot})[0][0]

