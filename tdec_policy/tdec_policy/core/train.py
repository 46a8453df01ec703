"""The seeded training loop over any ParallelEnv, with logs, evaluation and resumable checkpoints.

Output directory of a run::

    train.csv        one row per training episode (returns per task and holistic, losses)
    eval.csv         one row per evaluation (deterministic policy, fixed evaluation seeds)
    tb/              TensorBoard event files (same scalars)
    checkpoint.pt    metadata + learner state + per-robot actors   (see tdec_policy.core.checkpoint)
    replay.pt        replay buffer, for an exact --resume            (TrainConfig.save_replay)

Every random stream is derived from ``TrainConfig.seed``: network initialisation and
exploration (the learner's), replay sampling (the buffer's), and each training episode's env
seed (:func:`~tdec_policy.core.rollout.episode_seed`, a function of seed and episode index). A
resumed run restores counters, learner, optimiser and RNG states and, when saved, the replay,
so it continues exactly where the interrupted one stopped.
"""

from __future__ import annotations

import csv
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tdec_policy.core.algos import make_algo
from tdec_policy.core.algos.base import Learner
from tdec_policy.core.checkpoint import (
    CHECKPOINT_NAME,
    REPLAY_NAME,
    CheckpointError,
    load_checkpoint,
    save_atomic,
)
from tdec_policy.core.config import AlgoConfig, TrainConfig, from_dict, to_dict
from tdec_policy.core.rollout import EnvRunner, EpisodeResult, env_factory, episode_seed, evaluate
from tdec_policy.core.spec import EnvSpec, spec_from_env


@dataclass
class Run:
    """A constructed run: configs, env (+ evaluation env), learner and counters."""

    train_cfg: TrainConfig
    algo_cfg: AlgoConfig
    spec: EnvSpec
    learner: Learner
    runner: EnvRunner
    eval_runner: EnvRunner
    episode: int = 0  # episodes completed
    wall_time: float = 0.0  # seconds trained, summed over resumes


def build_run(train_cfg: TrainConfig, algo_cfg: AlgoConfig) -> Run:
    """Construct envs, probe their spec and build the learner, all seeded from ``train_cfg.seed``."""
    make = env_factory(
        train_cfg.scenario, train_cfg.env, train_cfg.num_agents, train_cfg.max_steps, train_cfg.env_kwargs
    )
    env, eval_env = make(), make()
    spec = spec_from_env(env, seed=train_cfg.seed)
    learner = make_algo(train_cfg.algo, spec, algo_cfg, seed=train_cfg.seed)
    return Run(
        train_cfg,
        algo_cfg,
        spec,
        learner,
        EnvRunner(env, spec, learner, train_cfg.max_steps),
        EnvRunner(eval_env, spec, learner, train_cfg.max_steps),
    )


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
                 episode: int, wall_time: float, with_replay: bool) -> None:
    """Write ``checkpoint.pt`` (and ``replay.pt``), each atomically: the one checkpoint format.

    ``tdec train`` and the ROS trainer node both write it, so ``tdec eval``, ``--resume`` and the
    agent node's ``checkpoint`` parameter read either.
    """
    save_atomic(
        out_dir / CHECKPOINT_NAME,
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
            out_dir / REPLAY_NAME,
            {"episode": episode, "replay": learner.buffer.state_dict(), "stager": learner.stager.state_dict()},
        )


def save_run(run: Run, out_dir: Path, with_replay: bool) -> None:
    """Checkpoint a headless run."""
    save_learner(out_dir, run.train_cfg, run.algo_cfg, run.spec, run.learner, run.episode, run.wall_time,
                 with_replay)


def load_run(path: str | Path, overrides: TrainConfig | None = None) -> tuple[Run, dict[str, Any]]:
    """Rebuild a run from its checkpoint (``overrides`` replaces the saved TrainConfig)."""
    ckpt = load_checkpoint(path)
    meta = ckpt["meta"]
    train_cfg = overrides or from_dict(TrainConfig, meta["train_config"])
    algo_cfg = from_dict(AlgoConfig, meta["algo_config"])
    run = build_run(train_cfg, algo_cfg)
    saved_spec = EnvSpec.from_dict(meta["spec"])
    if saved_spec != run.spec:
        raise CheckpointError(f"{path}: the environment changed since the checkpoint ({saved_spec} vs {run.spec})")
    run.learner.load_state_dict(ckpt["learner"])
    run.episode = int(ckpt["progress"]["episode"])
    run.wall_time = float(ckpt["progress"]["wall_time"])
    torch.set_rng_state(ckpt["torch_rng"])
    return run, ckpt


class Logger:
    """CSV files (appended on resume) and optional TensorBoard scalars."""

    def __init__(self, out_dir: Path, task_names: tuple[str, ...], tensorboard: bool) -> None:
        self.out_dir = out_dir
        self.task_cols = [f"task_{name}" for name in task_names]
        self.train_file = self._open("train.csv", ["episode", "env_steps", "updates", "wall_time", "return",
                                                   *self.task_cols, "success", "steps", "loss"])
        self.eval_file = self._open("eval.csv", ["episode", "env_steps", "wall_time", "mean_return",
                                                 "std_return", *self.task_cols, "success_rate"])
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out_dir / "tb"))

    def _open(self, name: str, header: list[str]) -> tuple[Any, Any]:
        path = self.out_dir / name
        fresh = not path.exists() or path.stat().st_size == 0
        f = path.open("a", newline="")
        writer = csv.writer(f)
        if fresh:
            writer.writerow(header)
        return f, writer

    def train(self, episode: int, learner: Learner, wall: float, result: EpisodeResult) -> None:
        loss = next(iter(learner.last_metrics.values()), float("nan"))
        success = "" if result.success is None else int(result.success)
        self.train_file[1].writerow([episode, learner.env_steps, learner.updates, f"{wall:.2f}",
                                     f"{result.holistic_return:.6g}", *(f"{x:.6g}" for x in result.task_returns),
                                     success, result.steps, f"{loss:.6g}"])
        if self.tb is not None:
            self.tb.add_scalar("train/return", result.holistic_return, episode)
            for col, x in zip(self.task_cols, result.task_returns, strict=True):
                self.tb.add_scalar(f"train/{col}", x, episode)
            for key, value in learner.last_metrics.items():
                self.tb.add_scalar(f"loss/{key}", value, episode)

    def eval(self, episode: int, learner: Learner, wall: float, stats: dict[str, Any]) -> None:
        rate = "" if stats["success_rate"] is None else f"{stats['success_rate']:.4f}"
        self.eval_file[1].writerow([episode, learner.env_steps, f"{wall:.2f}", f"{stats['mean_return']:.6g}",
                                    f"{stats['std_return']:.6g}", *(f"{x:.6g}" for x in stats["task_returns"]), rate])
        self.eval_file[0].flush()
        self.train_file[0].flush()
        if self.tb is not None:
            self.tb.add_scalar("eval/return", stats["mean_return"], episode)
            for col, x in zip(self.task_cols, stats["task_returns"], strict=True):
                self.tb.add_scalar(f"eval/{col}", x, episode)
            if stats["success_rate"] is not None:
                self.tb.add_scalar("eval/success_rate", stats["success_rate"], episode)

    def close(self) -> None:
        self.train_file[0].close()
        self.eval_file[0].close()
        if self.tb is not None:
            self.tb.close()


def train(
    train_cfg: TrainConfig,
    algo_cfg: AlgoConfig,
    out_dir: str | Path,
    resume: bool = False,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or with ``resume`` continue) one run into ``out_dir``; returns the last evaluation.

    Without ``resume`` an existing checkpoint in ``out_dir`` is an error rather than being
    silently overwritten. With ``resume`` the saved configs are used, except ``episodes`` (the
    total budget) and the logging switches from ``train_cfg``. ``stop_after`` ends this
    invocation after that many episodes (checkpointed; the schedule still spans ``episodes``),
    so a long run can be trained in slices that a later ``resume`` continues exactly.
    """
    out = Path(out_dir)
    torch.set_num_threads(max(1, train_cfg.num_threads))
    if (out / CHECKPOINT_NAME).exists() and not resume:
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if resume and (out / CHECKPOINT_NAME).exists():
        saved = from_dict(TrainConfig, load_checkpoint(out)["meta"]["train_config"])
        saved.episodes = train_cfg.episodes
        saved.progress, saved.tensorboard = train_cfg.progress, train_cfg.tensorboard
        run, _ = load_run(out, overrides=saved)
        replay_file = out / REPLAY_NAME
        if replay_file.exists():
            replay = load_checkpoint(replay_file)
            if int(replay["episode"]) == run.episode:
                run.learner.buffer.load_state_dict(replay["replay"])
                run.learner.stager.load_state_dict(replay["stager"])
        train_cfg = run.train_cfg
    else:
        out.mkdir(parents=True, exist_ok=True)
        run = build_run(train_cfg, algo_cfg)

    learner = run.learner
    logger = Logger(out, run.spec.task_names, train_cfg.tensorboard)
    recent: deque[EpisodeResult] = deque(maxlen=50)
    stats: dict[str, Any] | None = None
    bar = tqdm(total=train_cfg.episodes, initial=run.episode, disable=not train_cfg.progress,
               desc=f"{train_cfg.algo} seed {train_cfg.seed}", unit="ep", dynamic_ncols=True)
    start, steps_at_start = time.perf_counter(), learner.env_steps
    wall_at_start = run.wall_time
    last = train_cfg.episodes if stop_after is None else min(train_cfg.episodes, run.episode + stop_after)
    try:
        while run.episode < last:
            e = run.episode
            learner.begin_episode(e)
            learner.set_progress(e / train_cfg.episodes)
            result = run.runner.run_episode(episode_seed(train_cfg.seed, e), explore=True, train=True)
            run.episode += 1
            run.wall_time = wall_at_start + time.perf_counter() - start
            recent.append(result)
            logger.train(run.episode, learner, run.wall_time, result)
            if train_cfg.eval_interval > 0 and run.episode % train_cfg.eval_interval == 0:
                stats = evaluate(run.eval_runner, train_cfg.eval_episodes)
                logger.eval(run.episode, learner, run.wall_time, stats)
            if train_cfg.checkpoint_interval > 0 and run.episode % train_cfg.checkpoint_interval == 0:
                save_run(run, out, train_cfg.save_replay)
            if train_cfg.progress:
                elapsed = max(time.perf_counter() - start, 1e-9)
                task = np.mean([r.task_returns for r in recent], axis=0)
                bar.set_postfix_str(
                    f"steps/s {(learner.env_steps - steps_at_start) / elapsed:.0f} "
                    f"R {np.mean([r.holistic_return for r in recent]):.2f} "
                    f"tasks [{' '.join(f'{x:.1f}' for x in task)}]"
                    + (f" eval {stats['mean_return']:.2f}" if stats else ""),
                    refresh=False,
                )
                bar.update(1)
        if stats is None or (train_cfg.eval_interval > 0 and run.episode % train_cfg.eval_interval != 0):
            stats = evaluate(run.eval_runner, max(train_cfg.eval_episodes, 1))
            logger.eval(run.episode, learner, run.wall_time, stats)
        save_run(run, out, train_cfg.save_replay)
    finally:
        bar.close()
        logger.close()
    return {**stats, "episode": run.episode, "env_steps": learner.env_steps, "wall_time": run.wall_time}
