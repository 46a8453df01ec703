"""What holding would buy a B or C model: its actions, but a PD hold on the nearest target once that is close.

    python scripts/hold_near_targets.py results/C_mappo_shaped/mappo_tdec/seed_1/checkpoint.pt --within 0.2

A diagnostic of test time only, for issue 23's C limit (``precision_vs_collisions.py``: the learner covers
every target at some step in 98 % of episodes but its robots slip off the moving targets). On the first
``--episodes`` test seeds of ``tdec eval``, each robot takes the model's deterministic action, except when its
nearest target is within ``--within`` metres: then it takes ``tdec reference``'s steering law towards that
target, ``kp (T - A) + kd (v_T - v)`` (no assignment). The model was not trained with the hold, so this is a
bound from below on what a learner trained with one could do, not a learned result. Prints the model alone
and with the hold at each distance: success rate, mean return (as ``tdec eval``), contacts per episode, and
the share of the failed episodes that end with an idle robot (as ``precision_vs_collisions.py`` counts it:
an assignment failure, which a hold cannot fix).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from tdec_policy.core.evaluate import TEST_SEED_BASE
from tdec_policy.core.train import load_run
from tdec_sim.core.scenarios import COLLISIONS_KEY, REWARD_VECTOR_KEY, SUCCESS_KEY

KP, KD = 3.0, 1.5  # tdec reference's steer gains (core/reference.py)


def field_slices(layout: list[tuple[str, int]]) -> dict[str, slice]:
    """Where each named block of the observation layout sits."""
    slices, start = {}, 0
    for name, size in layout:
        slices[name] = slice(start, start + size)
        start += size
    return slices


def hold(obs: np.ndarray, actions: np.ndarray, fields: dict[str, slice], within: float) -> np.ndarray:
    """``actions`` [N, 2] with the PD law towards the nearest target for every robot within ``within`` of it."""
    n = len(obs)
    rel = obs[:, fields["target_relative_positions"]].reshape(n, -1, 2)
    velocities = (obs[:, fields["target_velocities"]].reshape(n, -1, 2) if "target_velocities" in fields
                  else np.zeros_like(rel))
    rows = np.arange(n)
    nearest = np.linalg.norm(rel, axis=-1).argmin(1)
    offset = rel[rows, nearest]
    pd = KP * offset + KD * (velocities[rows, nearest] - obs[:, fields["own_velocity"]])
    close = np.linalg.norm(offset, axis=-1) < within
    return np.clip(np.where(close[:, None], pd, actions), -1.0, 1.0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model")
    p.add_argument("--within", type=float, nargs="+", default=[0.2], help="hold distances in metres")
    p.add_argument("--episodes", type=int, default=1000)
    args = p.parse_args()
    torch.set_num_threads(1)
    run, _ = load_run(args.model)
    env, learner = run.eval_runner.env, run.learner
    names = env.possible_agents
    fields = field_slices(env.observation_layout())
    report: dict = {"model": args.model, "episodes": args.episodes}
    for within in [0.0, *args.within]:
        returns, successes, contacts, idle = [], [], [], []
        for j in range(args.episodes):
            obs, _ = env.reset(seed=TEST_SEED_BASE + j)
            total, count = 0.0, 0
            for _ in range(env.max_steps):
                o = np.stack([obs[name] for name in names])
                a = hold(o, learner.act(o, explore=False), fields, within)
                obs, _, _, _, infos = env.step({name: a[i] for i, name in enumerate(names)})
                total += sum(float(np.sum(infos[name][REWARD_VECTOR_KEY])) for name in names)
                count += sum(int(infos[name][COLLISIONS_KEY]) for name in names)
            returns.append(total)
            successes.append(all(bool(infos[name][SUCCESS_KEY]) for name in names))
            contacts.append(count)
            snap = env.snapshot()
            nearest = np.linalg.norm(snap.target_positions[:, None] - snap.robot_positions[None], axis=-1).argmin(1)
            idle.append(len(set(nearest.tolist())) < len(nearest))
        label = "model" if within == 0.0 else f"model, hold within {within} m"
        report[label] = {"success_rate": float(np.mean(successes)), "mean_return": float(np.mean(returns)),
                         "contacts_per_episode": float(np.mean(contacts)),
                         "idle_robot_of_failures": float(np.mean(
                             [i for i, ok in zip(idle, successes, strict=True) if not ok] or [0.0]))}
        print(label, json.dumps(report[label]), flush=True)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
