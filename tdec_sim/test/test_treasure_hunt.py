"""Simulation A: the grid rules of eq. (36) step by step."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.scenarios import COLLISIONS_KEY, REWARD_VECTOR_KEY, SUCCESS_KEY, TreasureHuntEnv
from tdec_sim.core.scenarios.treasure_hunt import DOWN, LEFT, RIGHT, UP, WAIT

MISS_MISS = [-1.0, -1.0]  # r_target1, r_target2 for an agent on neither target


def _env(cells, **kwargs) -> TreasureHuntEnv:
    env = TreasureHuntEnv(**kwargs)
    env.reset(options={"agent_cells": cells})
    return env


def _step(env, a1, a2):
    return env.step({"robot1": a1, "robot2": a2})


def _cells(env) -> list[list[int]]:
    """Agent cells read back through the public metre snapshot."""
    centre = (env.grid_size - 1) / 2
    return np.rint(env.snapshot().robot_positions / env.cell_size + centre).astype(int).tolist()


def test_wall_blocks_with_penalty():
    env = _env([[0, 0], [3, 3]])
    _, rewards, _, _, infos = _step(env, LEFT, WAIT)
    assert _cells(env) == [[0, 0], [3, 3]]
    np.testing.assert_array_equal(infos["robot1"][REWARD_VECTOR_KEY], [-1.5, -1.5])
    assert rewards["robot1"] == -3.0  # r_target1 + r_target2 + r_penalty = -1 - 1 - 1
    assert rewards["robot2"] == -2.0  # waiting is never penalised
    assert infos["robot1"][COLLISIONS_KEY] == 0  # a wall is not a robot collision
    _, rewards, _, _, _ = _step(env, DOWN, WAIT)
    assert rewards["robot1"] == -3.0
    env = _env([[5, 5], [3, 3]])
    _step(env, UP, RIGHT)
    assert _cells(env) == [[5, 5], [4, 3]]


def test_moving_into_the_same_cell_blocks_both():
    env = _env([[2, 2], [4, 2]])
    _, rewards, _, _, infos = _step(env, RIGHT, LEFT)
    assert _cells(env) == [[2, 2], [4, 2]]
    assert rewards == {"robot1": -3.0, "robot2": -3.0}
    assert infos["robot1"][COLLISIONS_KEY] == infos["robot2"][COLLISIONS_KEY] == 1


def test_swapping_blocks_both():
    env = _env([[2, 2], [3, 2]])
    _, rewards, _, _, _ = _step(env, RIGHT, LEFT)
    assert _cells(env) == [[2, 2], [3, 2]]
    assert rewards == {"robot1": -3.0, "robot2": -3.0}


def test_moving_into_a_staying_agent_blocks_the_mover_only():
    env = _env([[2, 2], [2, 3]])
    _, rewards, _, _, infos = _step(env, UP, WAIT)
    assert _cells(env) == [[2, 2], [2, 3]]
    assert rewards == {"robot1": -3.0, "robot2": -2.0}
    assert infos["robot1"][COLLISIONS_KEY] == 1 and infos["robot2"][COLLISIONS_KEY] == 0
    env = _env([[0, 1], [0, 0]])  # robot2 is blocked by the wall, so stays: robot1 cannot enter
    _, rewards, _, _, _ = _step(env, DOWN, LEFT)
    assert _cells(env) == [[0, 1], [0, 0]]
    assert rewards == {"robot1": -3.0, "robot2": -3.0}


def test_following_an_agent_that_moves_away_is_allowed():
    env = _env([[2, 2], [3, 2]])
    _, rewards, _, _, _ = _step(env, RIGHT, RIGHT)
    assert _cells(env) == [[3, 2], [4, 2]]
    assert rewards == {"robot1": -2.0, "robot2": -2.0}


def test_target_rewards():
    env = _env([[1, 3], [4, 2]])  # target1 at (1, 4), target2 at (4, 1)
    _, rewards, _, _, infos = _step(env, UP, WAIT)
    np.testing.assert_array_equal(infos["robot1"][REWARD_VECTOR_KEY], [5.0, -1.0])
    np.testing.assert_array_equal(infos["robot2"][REWARD_VECTOR_KEY], MISS_MISS)
    assert rewards["robot1"] == 4.0
    assert not infos["robot1"][SUCCESS_KEY]
    _, rewards, _, _, infos = _step(env, UP, WAIT)  # off target1 again
    assert rewards["robot1"] == -2.0
    env = _env([[1, 4], [4, 2]])
    _, _, _, _, infos = _step(env, LEFT, WAIT)  # stepping off target1 while r_penalty = 0
    np.testing.assert_array_equal(infos["robot1"][REWARD_VECTOR_KEY], MISS_MISS)
    env = _env([[0, 4], [4, 2]])
    _, _, _, _, infos = _step(env, LEFT, WAIT)  # blocked next to target1: no reward, penalty split
    np.testing.assert_array_equal(infos["robot1"][REWARD_VECTOR_KEY], [-1.5, -1.5])


def test_success_terminates_the_episode_when_asked():
    env = _env([[1, 3], [4, 2]], terminate_on_success=True)
    _, rewards, terminations, truncations, infos = _step(env, UP, DOWN)
    assert _cells(env) == [[1, 4], [4, 1]]
    assert rewards == {"robot1": 4.0, "robot2": 4.0}
    np.testing.assert_array_equal(infos["robot2"][REWARD_VECTOR_KEY], [-1.0, 5.0])
    assert all(terminations.values()) and not any(truncations.values())
    assert infos["robot1"][SUCCESS_KEY] and infos["robot2"][SUCCESS_KEY]
    assert env.agents == []


def test_success_does_not_end_the_episode_by_default():
    env = _env([[1, 3], [4, 2]])
    _, _, terminations, _, infos = _step(env, UP, DOWN)
    assert infos["robot1"][SUCCESS_KEY] and not any(terminations.values())
    _, rewards, _, _, infos = _step(env, WAIT, WAIT)
    assert rewards == {"robot1": 4.0, "robot2": 4.0} and infos["robot1"][SUCCESS_KEY]


def test_truncation_at_twenty_steps():
    env = _env([[0, 0], [5, 5]])
    for step in range(1, 21):
        _, _, terminations, truncations, _ = _step(env, WAIT, WAIT)
        assert all(truncations.values()) == (step == 20)
        assert not any(terminations.values())
    assert env.agents == []


def test_observation_is_normalised_cells():
    env = TreasureHuntEnv()
    obs, _ = env.reset(options={"agent_cells": [[0, 5], [2, 1]]})
    np.testing.assert_array_equal(obs["robot1"], np.array([0, 5, 2, 1], np.float32) / 5)
    np.testing.assert_array_equal(obs["robot2"], np.array([2, 1, 0, 5], np.float32) / 5)
    assert obs["robot1"].dtype == np.float32


def test_state_index_is_a_bijection_of_cell_pairs():
    env = TreasureHuntEnv(grid_size=4)
    seen = set()
    for c1 in range(16):
        for c2 in range(16):
            if c1 == c2:
                continue
            env.reset(options={"agent_cells": [[c1 % 4, c1 // 4], [c2 % 4, c2 // 4]]})
            s1, s2 = env.state_index("robot1"), env.state_index("robot2")
            assert s1 == c1 * 16 + c2 and s2 == c2 * 16 + c1
            seen.add(s1)
    assert len(seen) == 16 * 15 and max(seen) < env.num_states == 4**4


def test_random_spawn_avoids_targets_and_each_other():
    env = TreasureHuntEnv()
    for seed in range(200):
        env.reset(seed=seed)
        c = _cells(env)
        assert c[0] != c[1]
        assert [1, 4] not in c and [4, 1] not in c


def test_snapshot_maps_cells_to_metres():
    env = _env([[0, 0], [5, 5]])
    snap = env.snapshot()
    np.testing.assert_array_equal(snap.robot_positions, [[-2.5, -2.5], [2.5, 2.5]])
    np.testing.assert_array_equal(snap.target_positions, [[-1.5, 1.5], [1.5, -1.5]])
    assert snap.half_extent == 3.0
    _step(env, RIGHT, DOWN)
    snap = env.snapshot()
    np.testing.assert_array_equal(snap.robot_velocities, [[1.0, 0.0], [0.0, -1.0]])
    assert snap.time == 1.0


def test_invalid_actions_and_options_are_rejected():
    env = _env([[0, 0], [5, 5]])
    with pytest.raises(ValueError):
        _step(env, 5, WAIT)
    with pytest.raises(TypeError):
        _step(env, 1.5, WAIT)
    with pytest.raises(ValueError):
        env.reset(options={"agent_cells": [[0, 0], [0, 0]]})
    with pytest.raises(ValueError):
        TreasureHuntEnv(grid_size=3)  # default targets (1, 1) and (1, 1) coincide
    assert TreasureHuntEnv(grid_size=3, targets=[[0, 2], [2, 0]]).targets.tolist() == [[0, 2], [2, 0]]
