"""How well an actor-critic model's critics predict the return of its own deterministic policy.

For each agent i and the first ``--steps`` steps t of deterministic episodes on the seeds
10,000 + j, compares sum_k Q_k^i(s_t, a_t) (the sub-critics' sum; the one critic of madpg) with the
discounted Monte-Carlo return of agent i's holistic reward from t to the episode's end. It tells
a stall caused by a critic that cannot fit the returns from one that fits them as well as a
learner that keeps improving (docs/experiments/sim_b_plateau.md).

    python results/experiments/b_madpg_stall/critic_fit.py results/paper/B/madpg/seed_1/checkpoint.pt \\
        results/paper/B/madpg_tdec/seed_1/checkpoint.pt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tdec_policy.core.algos.actor_critic import ActorCritic, critic_input, member_forward
from tdec_policy.core.train import load_run

SEED_BASE = 10_000


def critic_fit(checkpoint: str, episodes: int, steps: int) -> dict[str, float]:
    """Bias, RMSE and correlation of the critics' sum against the Monte-Carlo returns."""
    run, _ = load_run(checkpoint)
    learner, runner = run.learner, run.eval_runner
    if not isinstance(learner, ActorCritic):
        raise SystemExit(f"{checkpoint}: not a madpg/madpg_tdec model")
    seen: dict[str, list[np.ndarray]] = {"obs": [], "act": [], "reward": []}
    act, rewards = learner.act, runner._rewards

    def recording_act(obs: np.ndarray, explore: bool) -> np.ndarray:
        a = act(obs, explore)
        seen["obs"].append(np.array(obs, np.float32))
        seen["act"].append(np.array(a, np.float32))
        return a

    def recording_rewards(*args: object) -> np.ndarray:
        r = rewards(*args)
        seen["reward"].append(np.array(r).sum(-1))  # [N]: the agent's holistic reward
        return r

    learner.act, runner._rewards = recording_act, recording_rewards  # type: ignore[method-assign]
    q_all, g_all = [], []
    for j in range(episodes):
        for v in seen.values():
            v.clear()
        runner.run_episode(SEED_BASE + j, explore=False, train=False)
        obs, acts = torch.from_numpy(np.stack(seen["obs"])), torch.from_numpy(np.stack(seen["act"]))
        reward = np.stack(seen["reward"])  # [T, N]
        returns, g = np.zeros_like(reward), np.zeros(reward.shape[1])
        for t in reversed(range(len(reward))):
            g = reward[t] + learner.cfg.gamma * g
            returns[t] = g
        with torch.no_grad():
            for i in range(reward.shape[1]):
                x = critic_input(i, obs[:, i], acts[:, i], acts)
                q = sum(member_forward(learner.critic, i * learner.num_tasks + k, x)[:, 0]
                        for k in range(learner.num_tasks))
                q_all.append(q.numpy()[:steps])  # type: ignore[union-attr]
                g_all.append(returns[:steps, i])
    q, g = np.concatenate(q_all), np.concatenate(g_all)
    err = q - g
    return {"critic": float(q.mean()), "return": float(g.mean()), "bias": float(err.mean()),
            "rmse": float(np.sqrt((err**2).mean())), "return_std": float(g.std()),
            "corr": float(np.corrcoef(q, g)[0, 1])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--steps", type=int, default=15, help="first steps of each episode compared "
                        "(later ones have too little of the episode left for the return to be the value)")
    args = parser.parse_args()
    for checkpoint in args.checkpoints:
        f = critic_fit(checkpoint, args.episodes, args.steps)
        print(f"{checkpoint}: critic {f['critic']:.2f}, return {f['return']:.2f} (std {f['return_std']:.2f}), "
              f"bias {f['bias']:+.2f}, rmse {f['rmse']:.2f}, correlation {f['corr']:.3f}")


if __name__ == "__main__":
    main()
