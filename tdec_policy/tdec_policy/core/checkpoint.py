"""Checkpoint files: written atomically, read only as plain tensors and containers.

A checkpoint is a ``torch.save`` of nested dicts/lists of tensors, numbers and strings. It is
always read with ``torch.load(weights_only=True)``, which cannot execute code, and a file that
needs more than that (a pickled arbitrary object) is refused with :class:`CheckpointError`
rather than unpickled: checkpoints travel between machines and robots.

Files of a run directory:

* ``checkpoint.pt`` -- run metadata (algo, scenario, spec, configs), learner state, and each
  robot's plain ``Actor`` state dict (actor-critic algorithms); small, what agents load.
* ``replay.pt`` -- the replay buffer, so that ``--resume`` continues exactly (optional).
* ``best.pt`` -- a checkpoint like ``checkpoint.pt`` of the run's best evaluation so far
  (:func:`is_better`), and ``best.json`` that evaluation (episode, success_rate, mean_return).

:func:`save_learner` writes both and :func:`restore_learner` reads them back; ``tdec train`` and
the ROS trainer node both use them, so ``tdec eval``, ``--resume`` and the agent node's
``checkpoint`` parameter read either's files.

A finished run publishes *models* instead (``kind: "model"``, :func:`save_model`): metadata, the
online weights (:meth:`~tdec_policy.core.algos.base.Learner.model_state`; an actor-critic's actors
once, as the robots' ``actors``), the progress, without optimiser state, target networks, RNG
streams or replay: a fifth to a quarter of a training checkpoint. ``tdec eval``/``render``, the
agent and deploy nodes load either kind (:func:`load_weights`); only a training checkpoint resumes.
"""

from __future__ import annotations

import json
import math
import os
import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from tdec_policy.core.config import AlgoConfig, TrainConfig, to_dict
from tdec_policy.core.errors import UserError
from tdec_policy.core.published import is_published_folder, model_file
from tdec_policy.core.spec import EnvSpec

if TYPE_CHECKING:
    from tdec_policy.core.algos.base import Learner

FORMAT = "tdec-checkpoint"
VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
REPLAY_NAME = "replay.pt"
BEST_NAME = "best.pt"
BEST_RECORD = "best.json"
MODEL_KIND = "model"  # a finished run's published model: weights only, it cannot resume


class CheckpointError(UserError, ValueError):
    """A checkpoint that is missing, unsafe to load, not a tdec checkpoint, or of the wrong kind."""


def save_atomic(path: str | Path, payload: dict[str, Any]) -> Path:
    """``torch.save`` to a temporary file in the same directory, then ``os.replace`` it into place.

    A reader (an agent node loading actors, a resumed run) never sees a half-written file, and
    a crash mid-write leaves the previous checkpoint intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save({"format": FORMAT, "version": VERSION, **payload}, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def is_better(stats: dict[str, Any], best: dict[str, Any] | None) -> bool:
    """Whether evaluation ``stats`` beats ``best``: success rate first (where the env reports one), then
    mean return; a tie keeps the earlier one."""
    if best is None:
        return True

    def score(s: dict[str, Any]) -> tuple[float, float]:
        return (-math.inf if s["success_rate"] is None else s["success_rate"], s["mean_return"])

    return score(stats) > score(best)


def write_best(run_dir: str | Path, record: dict[str, Any]) -> None:
    """Write ``best.json`` atomically (beside the ``best.pt`` it describes)."""
    path = Path(run_dir) / BEST_RECORD
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)


def read_best(run_dir: str | Path) -> dict[str, Any] | None:
    """The run's ``best.json`` record, or None when it has none yet."""
    path = Path(run_dir) / BEST_RECORD
    return json.loads(path.read_text()) if path.is_file() else None


def resolve(path: str | Path, name: str = CHECKPOINT_NAME) -> Path:
    """``path`` itself if it is a file, the model a published folder's manifest names (``results/published/<name>``),
    else ``path / name``."""
    path = Path(path)
    if is_published_folder(path):
        return model_file(path)
    return path / name if path.is_dir() else path


def load_checkpoint(path: str | Path, name: str = CHECKPOINT_NAME) -> dict[str, Any]:
    """Load a tdec checkpoint file (or ``name`` inside a run directory) safely."""
    file = resolve(path, name)
    if not file.is_file():
        raise CheckpointError(f"no checkpoint at {file}")
    try:
        data = torch.load(file, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = next((ln.strip() for ln in str(exc).splitlines() if "WeightsUnpickler error" in ln), "")
        raise CheckpointError(
            f"refusing to load {file}: it contains pickled Python objects beyond tensors and plain "
            f"containers, which could run arbitrary code; only checkpoints written by tdec are accepted. {reason}"
        ) from None
    except (RuntimeError, EOFError, OSError) as exc:
        raise CheckpointError(f"{file} is not a readable torch checkpoint: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{file} is not a tdec checkpoint (no format={FORMAT!r} marker)")
    if int(data.get("version", 0)) > VERSION:
        raise CheckpointError(f"{file} has checkpoint version {data['version']}, this tdec reads <= {VERSION}")
    return data


def check_run_file(checkpoint: dict[str, Any], file: str | Path) -> None:
    """Refuse a tdec file that is not a run's model or checkpoint (a replay buffer given to `tdec eval`)."""
    if "meta" not in checkpoint:
        what = "a replay buffer" if "replay" in checkpoint else "a tdec file without a run's metadata"
        raise CheckpointError(f"{file} is {what}, not a trained model: give a run directory, its checkpoint.pt "
                              "or its best.pt")


def run_metadata(train_cfg: TrainConfig, algo_cfg: AlgoConfig, spec: EnvSpec) -> dict[str, Any]:
    """What a checkpoint needs to rebuild the run (primitives only)."""
    return {
        "algo": train_cfg.algo,
        "scenario": train_cfg.scenario if not train_cfg.env else train_cfg.env,
        "spec": spec.to_dict(),
        "train_config": to_dict(train_cfg),
        "algo_config": to_dict(algo_cfg),
        "task_names": list(spec.task_names),
        "torch_version": str(torch.__version__),
    }


def save_learner(out_dir: Path, train_cfg: TrainConfig, algo_cfg: AlgoConfig, spec: EnvSpec, learner: Learner,
                 episode: int, wall_time: float, with_replay: bool, name: str = CHECKPOINT_NAME) -> None:
    """Write ``name`` (and ``replay.pt``), each atomically: the one checkpoint format."""
    save_atomic(
        Path(out_dir) / name,
        {
            "meta": run_metadata(train_cfg, algo_cfg, spec),
            "learner": learner.state_dict(include_replay=False),
            "actors": learner.export_actors() or [],
            "progress": {"episode": episode, "wall_time": wall_time},
            "torch_rng": torch.get_rng_state(),
        },
    )
    if with_replay:
        save_atomic(
            Path(out_dir) / REPLAY_NAME,
            {"episode": episode, **learner.replay_state()},
        )


def save_model(path: str | Path, meta: dict[str, Any], learner: Learner, progress: dict[str, Any],
               acting_only: bool) -> Path:
    """Write a published model: ``meta``, the online weights (only the acting ones with ``acting_only``),
    the learner's counters, the robots' actors and ``progress``, atomically."""
    counters = {"updates": learner.updates, "env_steps": learner.env_steps, "progress": learner.progress}
    return save_atomic(path, {"kind": MODEL_KIND, "meta": meta, "model": learner.model_state(acting_only),
                              "counters": counters, "actors": learner.export_actors() or [], "progress": progress})


def is_model(checkpoint: dict[str, Any]) -> bool:
    """Whether ``checkpoint`` is a published model (:func:`save_model`) rather than a training checkpoint."""
    return checkpoint.get("kind") == MODEL_KIND


def check_resumable(checkpoint: dict[str, Any], where: str | Path) -> None:
    """Refuse, in one line, to continue training from a published model."""
    if is_model(checkpoint):
        raise CheckpointError(
            f"{where} holds a finished run's published model (weights only, no optimiser state or replay): it "
            "evaluates, renders and deploys but cannot resume training; train a new run")


def load_weights(learner: Learner, checkpoint: dict[str, Any]) -> None:
    """Load either kind's weights and counters into ``learner`` for acting (evaluation, rendering, analysis)."""
    if not is_model(checkpoint):
        restore_learner(learner, checkpoint)
        return
    learner.load_model_state(checkpoint["model"], checkpoint["actors"])
    counters = checkpoint["counters"]
    learner.updates, learner.env_steps = int(counters["updates"]), int(counters["env_steps"])
    learner.progress = float(counters["progress"])


def restore_learner(learner: Learner, checkpoint: dict[str, Any], run_dir: str | Path | None = None) -> bool:
    """Load ``checkpoint``'s learner state (and torch's RNG) into ``learner``; the replay too if it matches.

    The replay in ``run_dir/replay.pt`` is restored only when it was written at the same episode as
    the checkpoint (a crash between the two writes must not pair a learner with another replay).
    Returns whether it was. A published model is refused: it holds no optimiser state to continue.
    """
    check_resumable(checkpoint, run_dir or "this checkpoint")
    learner.load_state_dict(checkpoint["learner"])
    torch.set_rng_state(checkpoint["torch_rng"])
    replay_file = None
    if run_dir is not None:
        run_dir = Path(run_dir)
        replay_file = (run_dir if run_dir.is_dir() else run_dir.parent) / REPLAY_NAME
    if replay_file is None or not replay_file.is_file():
        return False
    replay = load_checkpoint(replay_file)
    if int(replay["episode"]) != int(checkpoint["progress"]["episode"]):
        return False
    learner.load_replay_state(replay)
    return True
