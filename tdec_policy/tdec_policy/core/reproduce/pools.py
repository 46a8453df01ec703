"""The units of work, pure functions of bytes (a slice of a run, the scoring of models), and where they run:
in this process (:class:`SerialPool`) or as Ray tasks (:class:`RayPool`)."""

from __future__ import annotations

import logging
import os
import socket
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tdec_policy.core.config import AlgoConfig, TrainConfig, from_dict
from tdec_policy.core.reproduce.folder import SHIPPED


def _where() -> dict[str, Any]:
    """Host, process and (inside a Ray task) Ray node of the caller."""
    where: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid(), "node": None}
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        where["node"] = ray.get_runtime_context().get_node_id()
    return where


def run_slice(train_cfg: dict, algo_cfg: dict, files: dict[str, bytes], stop_after: int) -> dict[str, Any]:
    """Continue a run from ``files`` for ``stop_after`` episodes; return its new files, result and cost."""
    cpu, wall = time.process_time(), time.perf_counter()
    import torch

    from tdec_policy.core.train import train

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="tdec-slice-") as tmp:
        work = Path(tmp)
        for name, data in files.items():
            (work / name).write_bytes(data)
        result = train(from_dict(TrainConfig, train_cfg), from_dict(AlgoConfig, algo_cfg), work, resume=True,
                       stop_after=stop_after)
        out = {name: (work / name).read_bytes() for name in SHIPPED if (work / name).is_file()}
    return {"files": out, "result": result, "cpu_seconds": time.process_time() - cpu,
            "wall_seconds": time.perf_counter() - wall, **_where()}


def score_models(checkpoints: list[bytes], trials: int, seed_base: int) -> dict[str, Any]:
    """:func:`score_model` of each checkpoint: one task scores all of a run's candidates."""
    cpu, wall = time.process_time(), time.perf_counter()
    results = [score_model(c, trials, seed_base)["result"] for c in checkpoints]
    return {"results": results, "cpu_seconds": time.process_time() - cpu, "wall_seconds": time.perf_counter() - wall,
            **_where()}


def score_model(checkpoint: bytes, trials: int, seed_base: int, per_episode: bool = False) -> dict[str, Any]:
    """Deterministic evaluation of a checkpoint over ``trials`` episodes on seeds ``seed_base + j``
    (the test: ``tdec eval``'s seeds; the selection: ``SELECT_SEED_BASE``); ``per_episode`` adds the
    ``trials`` record: each episode's seed, holistic return and success."""
    cpu, wall = time.process_time(), time.perf_counter()
    import torch

    from tdec_policy.core.evaluate import evaluate_checkpoint

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="tdec-test-") as tmp:
        path = Path(tmp) / "best.pt"
        path.write_bytes(checkpoint)
        result = evaluate_checkpoint(path, trials, seed_base, per_episode=per_episode)
    run = result.pop("runs")[0]
    out: dict[str, Any] = {"result": result}
    if per_episode:
        out["trials"] = [{"seed": seed_base + j, "return": r, "success": s} for j, (r, s)
                         in enumerate(zip(run["episode_returns"], run["episode_successes"], strict=True))]
    return {**out, "cpu_seconds": time.process_time() - cpu, "wall_seconds": time.perf_counter() - wall,
            **_where()}


class SerialPool:
    """Runs each submitted call in this process, in order, when its result is asked for."""

    workers = 1

    def __init__(self) -> None:
        self.queue: deque[tuple[Any, Callable[..., Any], tuple]] = deque()

    def submit(self, token: Any, fn: Callable[..., Any], *args: Any) -> None:
        self.queue.append((token, fn, args))

    def in_flight(self) -> int:
        return len(self.queue)

    def next_done(self) -> tuple[Any, Any]:
        token, fn, args = self.queue.popleft()
        return token, fn(*args)

    def close(self) -> None:
        pass


class RayPool:
    """Each call is a Ray task of 1 CPU, retried ``max_retries`` times if its worker or node dies.

    Without ``address`` a local Ray is started with ``workers`` CPUs (default: this machine's cores),
    on the loopback interface, without dashboard, metrics or usage statistics; with ``address`` the
    driver joins that cluster (``ray start --head`` / ``ray start --address=...``) and ``workers``
    defaults to its CPUs.
    """

    def __init__(self, address: str | None, workers: int | None, max_retries: int) -> None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports home
        if not address:
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local only: bind to the loopback
        import ray

        self.ray = ray
        if address:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, logging_level=logging.WARNING,
                     log_to_driver=False, _system_config={"enable_metrics_collection": False})
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.remote = {fn: ray.remote(num_cpus=1, max_retries=max_retries)(fn)
                       for fn in (run_slice, score_model, score_models)}
        self.pending: dict[Any, Any] = {}

    def submit(self, token: Any, fn: Callable[..., Any], *args: Any) -> None:
        self.pending[self.remote[fn].remote(*args)] = token

    def in_flight(self) -> int:
        return len(self.pending)

    def next_done(self) -> tuple[Any, Any]:
        [ref], _ = self.ray.wait(list(self.pending), num_returns=1)
        token = self.pending.pop(ref)
        return token, self.ray.get(ref)

    def close(self) -> None:
        self.ray.shutdown()
