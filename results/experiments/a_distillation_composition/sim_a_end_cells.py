"""Where the two agents of simulation A stand when a model's evaluation episodes end.

Counts, over deterministic episodes on the selection seeds, the episodes that end with the agents
on distinct targets (a success), with one agent on a target, or with neither, and which target
each agent holds, and how often an agent shuttles between two cells at the end. It tells a policy
that splits the targets from one that dithers between them (Distillation in the README's Results A).

    python results/experiments/a_distillation_composition/sim_a_end_cells.py \\
        results/paper/A/distillation/seed_1/best.pt --episodes 1000
    python results/experiments/a_distillation_composition/sim_a_end_cells.py \\
        results/paper/A/distillation/seed_2/checkpoint.pt --compose max
"""

from __future__ import annotations

import argparse
import collections
from collections.abc import Callable

import numpy as np
import torch

from tdec_policy.core.algos.base import Learner
from tdec_policy.core.algos.distillation import Distillation
from tdec_policy.core.seeds import SELECT_SEED_BASE
from tdec_policy.core.train import load_run

TAIL = 6  # steps looked at for an agent that shuttles between two cells instead of holding one


def end_cells(
    checkpoint: str, episodes: int, teachers: tuple[int, ...] | None = None, compose: str | None = None
) -> collections.Counter:
    """Counter of end states: "distinct targets" / "one agent on a target" / "no agent on a target",
    and "agent targets (k1, k2)" with k the target an agent stands on (0: none).

    ``teachers`` (a distillation model only): agent i acts greedily on its phase-1 teacher
    ``teachers[i]`` (1-based) instead of the student, to see whether the teachers can split the targets;
    ``compose`` ("max" or "sum"): every agent acts greedily on its teachers' elementwise max or sum.
    """
    run, _ = load_run(checkpoint)
    if run.train_cfg.scenario != "treasure_hunt":
        raise SystemExit(f"{checkpoint}: not a simulation A (treasure_hunt) model")
    if teachers is not None:
        run.learner.act = teacher_policy(run.learner, teachers)
    if compose is not None:
        run.learner.act = composed_policy(run.learner, compose)
    env = run.eval_runner.env
    count: collections.Counter = collections.Counter()
    for j in range(episodes):
        trail: list[np.ndarray] = []

        def record(t: int, infos: dict, trail: list[np.ndarray] = trail) -> None:
            trail.append(env.snapshot().robot_positions.copy())

        run.eval_runner.run_episode(SELECT_SEED_BASE + j, explore=False, train=False, on_step=record)
        for i, path in enumerate(np.stack(trail[-TAIL:], axis=1), start=1):  # [agent, TAIL, 2]
            if len({tuple(p) for p in np.round(path, 6)}) == 2:
                count[f"agent {i} alternates between 2 cells over the last {TAIL} steps"] += 1
        snap = env.snapshot()
        gap = np.linalg.norm(snap.robot_positions[:, None] - snap.target_positions[None], axis=-1)
        on = gap < 1e-6  # [agent, target]: standing on the target's cell
        held = tuple(int(np.argmax(row)) + 1 if row.any() else 0 for row in on)
        on_target = sum(k > 0 for k in held)
        count[("no agent on a target", "one agent on a target", "distinct targets")[on_target]] += 1
        count[f"agent targets {held}"] += 1
    return count


def teacher_values(learner: Learner, flag: str) -> Callable[[np.ndarray], torch.Tensor]:
    """The phase-1 teachers' values [N, M, A] of a Distillation learner at one observation per agent."""
    if not isinstance(learner, Distillation):
        raise SystemExit(f"{flag} needs a distillation model")

    def values(obs: np.ndarray) -> torch.Tensor:
        with torch.no_grad():
            x = torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(1)
            return learner.sub_q(learner.online["q"], x)[:, :, 0]

    return values


def teacher_policy(learner: Learner, teachers: tuple[int, ...]) -> Callable[[np.ndarray, bool], np.ndarray]:
    """Greedy actions of agent i's teacher ``teachers[i]`` (1-based) of a Distillation learner."""
    values, pick = teacher_values(learner, "--teachers"), torch.tensor(teachers) - 1
    return lambda obs, explore: values(obs)[torch.arange(len(teachers)), pick].argmax(-1).numpy()


def composed_policy(learner: Learner, compose: str) -> Callable[[np.ndarray, bool], np.ndarray]:
    """Greedy actions on max_k Q_k^i or sum_k Q_k^i, agent i's phase-1 teachers composed."""
    values = teacher_values(learner, "--compose")
    return lambda obs, explore: (values(obs).amax(1) if compose == "max" else values(obs).sum(1)).argmax(-1).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--teachers", help="distillation: act with these phase-1 teachers, e.g. 2,1 "
                        "(agent 1 on its target-2 teacher, agent 2 on its target-1 teacher)")
    parser.add_argument("--compose", choices=("max", "sum"), help="distillation: every agent acts on its "
                        "teachers' elementwise max or sum (the compositions distill_match=max is built on)")
    args = parser.parse_args()
    if args.teachers and args.compose:
        parser.error("--teachers and --compose are exclusive")
    teachers = tuple(int(k) for k in args.teachers.split(",")) if args.teachers else None
    for label, n in sorted(end_cells(args.checkpoint, args.episodes, teachers, args.compose).items()):
        print(f"{label:24s} {n:5d}  {100.0 * n / args.episodes:5.1f} %")


if __name__ == "__main__":
    main()
