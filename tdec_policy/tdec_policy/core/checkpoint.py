"""Checkpoint files: written atomically, read only as plain tensors and containers.

A checkpoint is a ``torch.save`` of nested dicts/lists of tensors, numbers and strings. It is
always read with ``torch.load(weights_only=True)``, which cannot execute code, and a file that
needs more than that (a pickled arbitrary object) is refused with :class:`CheckpointError`
rather than unpickled: checkpoints travel between machines and robots.

Files of a run directory:

* ``checkpoint.pt`` -- run metadata (algo, scenario, spec, configs), learner state, and each
  robot's plain ``Actor`` state dict (actor-critic algorithms); small, what agents load.
* ``replay.pt`` -- the replay buffer, so that ``--resume`` continues exactly (optional).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch

FORMAT = "tdec-checkpoint"
VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
REPLAY_NAME = "replay.pt"


class CheckpointError(ValueError):
    """A checkpoint that is missing, unsafe to load, or not a tdec checkpoint."""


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


def resolve(path: str | Path, name: str = CHECKPOINT_NAME) -> Path:
    """``path`` itself if it is a file, else ``path / name``."""
    path = Path(path)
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
