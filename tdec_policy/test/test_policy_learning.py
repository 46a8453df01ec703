"""Learning sanity: MADPG-TDec beats a random policy on 2-robot navigation within a short budget."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tdec_policy.core.config import paper_defaults
from tdec_policy.core.rollout import EnvRunner, evaluate
from tdec_policy.core.train import build_run, train

pytestmark = pytest.mark.cross_cpu


class RandomPolicy:
    """Uniform random forces: the baseline that any learned policy must beat."""

    discrete = False
    uses_state_index = False

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, (obs.shape[0], 2)).astype(np.float32)


def test_madpg_tdec_beats_random_on_two_robot_navigation(tmp_path: Path) -> None:
    returns = []
    for seed in (1, 2, 3):
        t, a = paper_defaults("navigation")  # Table III, except a faster target update for 150 episodes
        t.num_agents, t.episodes, t.seed = 2, 150, seed
        t.eval_interval, t.eval_episodes, t.progress, t.tensorboard = 0, 20, False, False
        a.tau, a.learning_starts = 0.01, 500
        returns.append(train(t, a, tmp_path / f"seed_{seed}")["mean_return"])
    run = build_run(t, a)
    random_return = evaluate(EnvRunner(run.eval_runner.env, run.spec, RandomPolicy(), 50), 20)["mean_return"]
    margin = abs(random_return)
    assert all(r > random_return + 0.1 * margin for r in returns), (returns, random_return)
    assert np.mean(returns) > random_return + 0.2 * margin, (returns, random_return)
