"""The seeded training loop over any ParallelEnv: episodes, evaluations, resumable checkpoints.

Output directory of a run::

    train.csv        one row per training episode (returns per task and holistic, losses)
    eval.csv         one row per evaluation (deterministic policy, fixed evaluation seeds)
    tb/              TensorBoard event files (same scalars)
    checkpoint.pt    metadata + learner state + per-robot actors   (see tdec_policy.core.checkpoint)
    replay.pt        replay buffer, for an exact --resume            (TrainConfig.save_replay)
    best.pt          the same at the best evaluation so far (no replay; ordering: checkpoint.is_better)
    best.json        that evaluation: episode, success_rate, mean_return

Once the run has trained its ``episodes``, :func:`publish` rewrites checkpoint.pt and best.pt as
published models (weights only) and deletes replay.pt: a finished run keeps what a user loads.

Every random stream is derived from ``TrainConfig.seed``: network initialisation and
exploration (the learner's), replay sampling (the buffer's), and each training episode's env
seed (:func:`~tdec_policy.core.rollout.episode_seed`, a function of seed and episode index). A
resumed run restores counters, learner, optimiser and RNG states and, when saved, the replay,
so it continues exactly where the interrupted one stopped.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tdec_policy.core.algos import ALGORITHMS, algo_info, make_algo
from tdec_policy.core.algos.base import Learner
from tdec_policy.core.checkpoint import (
    BEST_NAME,
    CHECKPOINT_NAME,
    REPLAY_NAME,
    CheckpointError,
    check_resumable,
    check_run_file,
    is_better,
    is_model,
    load_checkpoint,
    load_weights,
    read_best,
    restore_learner,
    save_learner,
    save_model,
    write_best,
)
from tdec_policy.core.config import AlgoConfig, TrainConfig, from_dict, json_objects
from tdec_policy.core.errors import UserError
from tdec_policy.core.logs import Logger
from tdec_policy.core.rollout import (
    EnvRunner,
    EpisodeResult,
    MixedRunner,
    env_factory,
    episode_seed,
    evaluate,
    merge_env_kwargs,
)
from tdec_policy.core.spec import EnvSpec, spec_from_env, spec_mismatch, task_kind
from tdec_sim.core.maps import MapError

log = logging.getLogger(__name__)
# value_ratio beyond which training warns: with clip_targets the raw targets sit at about 1.00 once
# the values reach the bound, so the alarm leaves a margin; a run that diverges passes 2 quickly.
VALUE_RATIO_ALARM = 1.05


@dataclass
class Run:
    """A constructed run: configs, env (+ evaluation env), learner and counters."""

    train_cfg: TrainConfig
    algo_cfg: AlgoConfig
    spec: EnvSpec
    learner: Learner
    runner: EnvRunner | MixedRunner
    eval_runner: EnvRunner | MixedRunner
    episode: int = 0  # episodes completed
    wall_time: float = 0.0  # seconds trained, summed over resumes


def build_run(train_cfg: TrainConfig, algo_cfg: AlgoConfig) -> Run:
    """Construct envs, probe their spec and build the learner, all seeded from ``train_cfg.seed``.

    With ``env_mix`` every member is a team of its own (an env and its spec, for training and for the
    evaluations); the run's spec is the first member's, and the learner, which must take any team
    (``any_team``), acts in each episode's."""
    where = (train_cfg.scenario, train_cfg.env, train_cfg.num_agents, train_cfg.max_steps)
    members = env_mix(train_cfg.env_mix)
    if members and not algo_info(train_cfg.algo).any_team:
        raise MixError(f"env_mix trains one model for several teams; {train_cfg.algo} drives one team only "
                         f"(choose one of {', '.join(n for n, i in ALGORITHMS.items() if i.any_team)})")
    train_kwargs = merge_env_kwargs(train_cfg.env_kwargs, train_cfg.train_env_kwargs)
    try:
        envs = [(env_factory(*where, merge_env_kwargs(train_kwargs, m))(), env_factory(*where, merge_env_kwargs(
            train_cfg.env_kwargs, m))()) for m in members or [""]]  # evaluations score the unshaped reward
    except MapError as exc:
        raise UnusableMapError(str(exc)) from None
    specs = [spec_from_env(env, seed=train_cfg.seed) for env, _ in envs]
    learner = make_algo(train_cfg.algo, specs[0], algo_cfg, seed=train_cfg.seed)
    runners = [EnvRunner(env, spec, learner, train_cfg.max_steps) for (env, _), spec in zip(envs, specs, strict=True)]
    # A learner for any team observes the evaluations' world as it is (train_env_kwargs may add blocks for its
    # values alone: the obstacles world's critic_records); the others see one world, as before.
    eval_specs = [spec_from_env(ev, seed=train_cfg.seed) for _, ev in envs] if algo_info(
        train_cfg.algo).any_team else specs
    evals = [EnvRunner(ev, spec, learner, train_cfg.max_steps) for (_, ev), spec in zip(envs, eval_specs, strict=True)]
    if not members:
        return Run(train_cfg, algo_cfg, specs[0], learner, runners[0], evals[0])
    return Run(train_cfg, algo_cfg, specs[0], learner, MixedRunner(runners), MixedRunner(evals))


class RunExistsError(UserError, FileExistsError):
    """``--out`` already holds a run and ``--resume`` was not given."""


class MixError(UserError, ValueError):
    """A mix of teams for a learner that drives one team only (``tdec`` says it in one line, exit 2)."""


class UnusableMapError(UserError, ValueError):
    """A map the run names that its world cannot use (``tdec`` says it in one line, exit 2)."""


def env_mix(text: str) -> list[str]:
    """``TrainConfig.env_mix`` as one JSON object (text) per member; [] for one team."""
    return [json.dumps(m) for m in json_objects("env_mix", text)]


def same_team_kind(saved: EnvSpec, now: EnvSpec) -> bool:
    """Whether a model of a learner for any team, saved for ``saved``, can act in ``now``: the same blocks of
    observation (their sizes may differ), actions and kinds of sub-task."""
    def kind(spec: EnvSpec) -> tuple:
        return ([name for name, _ in spec.obs_layout], spec.continuous, spec.act_dim, spec.act_low, spec.act_high,
                spec.reward_vector, sorted({task_kind(n) for n in spec.task_names}))
    return kind(saved) == kind(now)


def save_run(run: Run, out_dir: Path, with_replay: bool) -> None:
    """Checkpoint a headless run (:func:`~tdec_policy.core.checkpoint.save_learner`)."""
    save_learner(out_dir, run.train_cfg, run.algo_cfg, run.spec, run.learner, run.episode, run.wall_time,
                 with_replay)


def keep_best(run: Run, out_dir: Path, stats: dict[str, Any], best: dict[str, Any] | None) -> dict[str, Any] | None:
    """After an evaluation: if it beats ``best``, write best.pt (no replay) and best.json; return the best."""
    if not is_better(stats, best):
        return best
    best = {"episode": run.episode, "success_rate": stats["success_rate"], "mean_return": stats["mean_return"]}
    save_learner(out_dir, run.train_cfg, run.algo_cfg, run.spec, run.learner, run.episode, run.wall_time,
                 with_replay=False, name=BEST_NAME)
    write_best(out_dir, best)
    return best


def load_run(path: str | Path, overrides: TrainConfig | None = None,
             with_replay: bool = False) -> tuple[Run, dict[str, Any]]:
    """Rebuild a run from its checkpoint (``overrides`` replaces the saved TrainConfig), its replay if asked."""
    ckpt = load_checkpoint(path)
    check_run_file(ckpt, path)
    meta = ckpt["meta"]
    train_cfg = overrides or from_dict(TrainConfig, meta["train_config"])
    algo_cfg = from_dict(AlgoConfig, meta["algo_config"])
    run = build_run(train_cfg, algo_cfg)
    saved_spec = EnvSpec.from_dict(meta["spec"])
    if not saved_spec.obs_layout:  # saved before specs carried the layout: nothing to compare it with
        saved_spec = dataclasses.replace(saved_spec, obs_layout=run.spec.obs_layout)
    if saved_spec != run.spec and not (algo_info(train_cfg.algo).any_team and same_team_kind(saved_spec, run.spec)):
        raise CheckpointError(f"{path}: {spec_mismatch(saved_spec, run.spec)}")
    if with_replay:
        restore_learner(run.learner, ckpt, path)
    else:
        load_weights(run.learner, ckpt)
    run.episode = int(ckpt["progress"]["episode"])
    run.wall_time = float(ckpt["progress"]["wall_time"])
    return run, ckpt


def publish(run_dir: str | Path) -> bool:
    """Rewrite a finished run's files as published models: checkpoint.pt (the final model) keeps every online
    network, for analyses of the critics or teachers; best.pt only the acting ones; replay.pt goes.

    Idempotent: a file that already is a model is left alone. Returns whether anything changed.
    """
    run_dir, changed = Path(run_dir), False
    for name, acting_only in ((CHECKPOINT_NAME, False), (BEST_NAME, True)):
        file = run_dir / name
        if not file.is_file() or is_model(ckpt := load_checkpoint(file)):
            continue
        run, _ = load_run(file)
        save_model(file, ckpt["meta"], run.learner, ckpt["progress"], acting_only)
        changed = True
    if (run_dir / REPLAY_NAME).is_file():
        (run_dir / REPLAY_NAME).unlink()
        changed = True
    return changed


def train(
    train_cfg: TrainConfig,
    algo_cfg: AlgoConfig,
    out_dir: str | Path,
    resume: bool = False,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or with ``resume`` continue) one run into ``out_dir``; returns the last evaluation and ``best``.

    Without ``resume`` an existing checkpoint in ``out_dir`` is an error rather than being
    silently overwritten. With ``resume`` the saved configs are used, except ``episodes`` (the
    total budget) and the logging switches from ``train_cfg``. ``stop_after`` ends this
    invocation after that many episodes (checkpointed; the schedule still spans ``episodes``),
    so a long run can be trained in slices that a later ``resume`` continues exactly. After every
    evaluation the best one so far is kept as best.pt (:func:`keep_best`); a run that reaches
    ``episodes`` is published (:func:`publish`) and cannot be resumed any more.
    """
    out = Path(out_dir)
    torch.set_num_threads(max(1, train_cfg.num_threads))
    if (out / CHECKPOINT_NAME).exists() and not resume:
        raise RunExistsError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if resume and (out / CHECKPOINT_NAME).exists():
        checkpoint = load_checkpoint(out)
        check_resumable(checkpoint, out)
        saved = from_dict(TrainConfig, checkpoint["meta"]["train_config"])
        saved.episodes = train_cfg.episodes
        saved.progress, saved.tensorboard = train_cfg.progress, train_cfg.tensorboard
        run, _ = load_run(out, overrides=saved, with_replay=True)
        train_cfg = run.train_cfg
    else:
        run = build_run(train_cfg, algo_cfg)  # first: a world or learner that refuses its settings leaves no folder
        out.mkdir(parents=True, exist_ok=True)

    learner = run.learner
    best = read_best(out) if run.episode > 0 else None
    logger = Logger(out, run.runner.task_names, train_cfg.tensorboard, after=run.episode)
    recent: deque[EpisodeResult] = deque(maxlen=50)
    stats: dict[str, Any] | None = None
    bar = tqdm(total=train_cfg.episodes, initial=run.episode, disable=not train_cfg.progress,
               desc=f"{train_cfg.algo} seed {train_cfg.seed}", unit="ep", dynamic_ncols=True)
    start, steps_at_start = time.perf_counter(), learner.env_steps
    wall_at_start = run.wall_time
    last = train_cfg.episodes if stop_after is None else min(train_cfg.episodes, run.episode + stop_after)
    warned_values = False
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
            if not warned_values and learner.last_metrics.get("value_ratio", 0.0) > VALUE_RATIO_ALARM:
                warned_values = True
                log.warning("episode %d: TD targets %.2fx the largest return the rewards allow "
                            "(max|r| / (1 - gamma)); the values are diverging%s", run.episode,
                            learner.last_metrics["value_ratio"],
                            " (clip_targets holds the targets inside)" if learner.cfg.clip_targets else "")
            if train_cfg.eval_interval > 0 and run.episode % train_cfg.eval_interval == 0:
                stats = evaluate(run.eval_runner, train_cfg.eval_episodes)
                logger.eval(run.episode, learner, run.wall_time, stats)
                best = keep_best(run, out, stats, best)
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
            best = keep_best(run, out, stats, best)
        save_run(run, out, train_cfg.save_replay)
    finally:
        bar.close()
        logger.close()
    if run.episode >= train_cfg.episodes:
        publish(out)
    return {**stats, "episode": run.episode, "env_steps": learner.env_steps, "wall_time": run.wall_time, "best": best}
