"""Contract tests every scenario must pass: PettingZoo API, reward-vector sum, layout, seeding."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from tdec_sim.core.scenarios import (
    COLLISIONS_KEY,
    REWARD_VECTOR_KEY,
    SCENARIOS,
    SUCCESS_KEY,
    TASK_NAMES_KEY,
    make_env,
)

NAMES = sorted(SCENARIOS)


def _random_rollout(env, seed: int, steps: int):
    """(observations, rewards, infos) of ``steps`` steps under seeded random actions, resetting as needed."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for a, space in enumerate(spaces.values()):
        space.seed(seed + a)
    history = []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        actions = {a: spaces[a].sample() for a in env.agents}
        if rng.random() < 0.1:  # out-of-range continuous actions must be clipped, not rejected
            actions = {a: act * 3.0 if isinstance(act, np.ndarray) else act for a, act in actions.items()}
        obs, rewards, _, _, infos = env.step(actions)
        history.append((obs, rewards, infos))
    return history


def test_registry_lists_the_three_paper_scenarios_and_obstacles():
    assert set(SCENARIOS) == {"navigation", "dynamic_targets", "treasure_hunt", "obstacles"}
    for name in NAMES:
        env = make_env(name)
        assert env.metadata["name"]
        assert env.render_mode is None
    with pytest.raises(ValueError, match="unknown scenario"):
        make_env("simple_spread")


def test_num_agents_and_max_steps_reach_the_constructor():
    env = make_env("navigation", num_agents=5, max_steps=7)
    assert env.possible_agents == [f"robot{i}" for i in range(1, 6)]
    assert env.task_names == tuple(f"target{k}" for k in range(1, 6))
    env.reset(seed=0)
    for _ in range(7):
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env.agents == []
    assert make_env("dynamic_targets").num_robots == 4


@pytest.mark.parametrize("name", NAMES)
def test_parallel_api(name):
    parallel_api_test(make_env(name), num_cycles=200)


@pytest.mark.parametrize("name", NAMES)
def test_parallel_seed(name):
    parallel_seed_test(lambda: make_env(name), num_cycles=100)


@pytest.mark.parametrize("name", NAMES)
def test_holistic_reward_is_exactly_the_sum_of_the_vector(name):
    env = make_env(name)
    for obs, rewards, infos in _random_rollout(env, seed=3, steps=300):
        for a in env.possible_agents:
            vec = infos[a][REWARD_VECTOR_KEY]
            assert vec.dtype == np.float64 and vec.shape == (env.num_tasks,)
            assert rewards[a] == vec.sum()
            assert infos[a][TASK_NAMES_KEY] == env.task_names
            assert isinstance(infos[a][COLLISIONS_KEY], int)
            assert isinstance(infos[a][SUCCESS_KEY], bool)
            assert env.observation_space(a).contains(obs[a])


@pytest.mark.parametrize("name", NAMES)
def test_observation_layout_matches_the_space(name):
    env = make_env(name)
    layout = env.observation_layout()
    assert len({seg for seg, _ in layout}) == len(layout)
    for a in env.possible_agents:
        assert env.observation_space(a).shape == (sum(size for _, size in layout),)
        assert env.observation_space(a).dtype == np.float32


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_trajectory_other_seed_other_trajectory(name):
    def flat(history):
        return np.concatenate(
            [
                np.concatenate([np.ravel(o[a]) for a in sorted(o)] + [np.array(sorted(r.items()))[:, 1].astype(float)])
                for o, r, _ in history
            ]
        )

    a = flat(_random_rollout(make_env(name), seed=11, steps=120))
    b = flat(_random_rollout(make_env(name), seed=11, steps=120))
    c = flat(_random_rollout(make_env(name), seed=12, steps=120))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("name", NAMES)
def test_reseeding_the_same_env_replays_the_episode(name):
    env = make_env(name)
    first = _random_rollout(env, seed=5, steps=15)
    _random_rollout(env, seed=6, steps=40)  # leave the env in some other state
    again = _random_rollout(env, seed=5, steps=15)
    for (o1, r1, _), (o2, r2, _) in zip(first, again, strict=True):
        assert r1 == r2
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)


@pytest.mark.parametrize("name", NAMES)
def test_snapshot_is_in_metres_and_inside_the_room(name):
    env = make_env(name)
    with pytest.raises(RuntimeError):
        env.snapshot()
    env.reset(seed=0)
    snap = env.snapshot()
    n, m = len(env.possible_agents), env.num_tasks
    assert snap.robot_positions.shape == (n, 2) and snap.robot_velocities.shape == (n, 2)
    assert snap.target_positions.shape == (m, 2) and snap.target_velocities.shape == (m, 2)
    assert np.abs(snap.robot_positions).max() <= snap.half_extent - snap.robot_radius
    assert np.abs(snap.target_positions).max() <= snap.half_extent - snap.target_radius
    assert snap.time == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_stepping_a_finished_episode_fails_loudly(name):
    env = make_env(name, max_steps=1)
    with pytest.raises(RuntimeError):
        env.step({})
    _random_rollout(env, seed=0, steps=1)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
