"""Simulation B: physics, eq. (38) rewards, collision penalty, success and truncation."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.scenarios import COLLISIONS_KEY, REWARD_VECTOR_KEY, SUCCESS_KEY, NavigationEnv

R = 0.15


def _still(env: NavigationEnv) -> dict[str, np.ndarray]:
    return {a: np.zeros(2, np.float32) for a in env.possible_agents}


def _push(env: NavigationEnv, forces: dict[int, tuple[float, float]]) -> dict[str, np.ndarray]:
    """Zero actions except the given 0-based robots."""
    actions = _still(env)
    for i, f in forces.items():
        actions[env.possible_agents[i]] = np.array(f, np.float32)
    return actions


def test_reward_vector_is_eq38_computed_from_the_geometry():
    env = NavigationEnv(num_agents=4, half_extent=0.8)
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    while env.agents:
        _, rewards, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        snap = env.snapshot()
        dist = np.linalg.norm(snap.target_positions[:, None] - snap.robot_positions[None], axis=2)
        for a in env.possible_agents:
            rho = -1.0 if infos[a][COLLISIONS_KEY] > 0 else 0.0
            np.testing.assert_allclose(infos[a][REWARD_VECTOR_KEY], -dist.min(axis=1) + rho, atol=1e-12)
            assert rewards[a] == pytest.approx(-dist.min(axis=1).sum() + env.num_targets * rho, abs=1e-12)


def test_cover_bonus_adds_to_each_covered_sub_task_only():
    """A robot on target 1 (inside success_distance) and none near target 2: only sub-task 1 gets the bonus."""
    plain, shaped = NavigationEnv(num_agents=2), NavigationEnv(num_agents=2, cover_bonus=0.5)
    options = {"robot_positions": [[-0.5, 0.0], [0.5, 0.5]], "target_positions": [[-0.45, 0.0], [0.5, -0.5]]}
    for env in (plain, shaped):
        env.reset(seed=0, options=options)
    infos = [env.step(_still(env))[4] for env in (plain, shaped)]
    for a in plain.possible_agents:
        np.testing.assert_allclose(infos[1][a][REWARD_VECTOR_KEY] - infos[0][a][REWARD_VECTOR_KEY], [0.5, 0.0])
    with pytest.raises(ValueError, match="cover_bonus must be finite"):
        NavigationEnv(cover_bonus=float("nan"))


def test_penalty_fires_when_robots_overlap_and_only_for_them():
    env = NavigationEnv(num_agents=3)
    env.reset(options={"robot_positions": [[0.0, 0.0], [2 * R - 0.01, 0.0], [-0.6, -0.6]]})
    _, rewards, _, _, infos = env.step(_still(env))
    assert [infos[a][COLLISIONS_KEY] for a in env.possible_agents] == [1, 1, 0]
    vec1, vec3 = infos["robot1"][REWARD_VECTOR_KEY], infos["robot3"][REWARD_VECTOR_KEY]
    np.testing.assert_array_equal(vec1, vec3 - 1.0)  # same -min distances, plus rho = -1 per task
    assert rewards["robot1"] == pytest.approx(rewards["robot3"] - 3.0)


@pytest.mark.parametrize(("rule", "charged_while_resting"), [("onset", 0), ("every_step", 1)])
def test_resting_contact_is_one_collision_under_onset_and_charged_every_step_under_every_step(
    rule: str, charged_while_resting: int
):
    env = NavigationEnv(num_agents=3, collision_rule=rule)
    env.reset(options={"robot_positions": [[0.0, 0.0], [2 * R - 0.01, 0.0], [-0.6, -0.6]]})
    _, _, _, _, infos = env.step(_still(env))
    assert [infos[a][COLLISIONS_KEY] for a in env.possible_agents] == [1, 1, 0]  # the contact begins
    # the solver pushes them apart down to pymunk's collision slop; they then rest in contact
    for _ in range(30):
        _, _, _, _, infos = env.step(_still(env))
        assert infos["robot1"][COLLISIONS_KEY] == charged_while_resting
    p = env.snapshot().robot_positions
    assert 2 * R - 0.01 * R - 1e-6 < np.linalg.norm(p[0] - p[1]) < 2 * R


def test_onset_charges_each_new_collision_once():
    """Two head-on collisions, separated by a bounce: two penalties under onset, one per collision."""
    env = NavigationEnv(num_agents=2, substeps=1, half_extent=0.6, max_steps=60)
    env.reset(options={"robot_positions": [[-0.3, 0.0], [0.3, 0.0]]})
    charged = []
    for step in range(60):
        drive = {0: (1.0, 0.0), 1: (-1.0, 0.0)} if step < 4 or 30 <= step < 34 else {}
        _, _, _, _, infos = env.step(_push(env, drive))
        charged.append(infos["robot1"][COLLISIONS_KEY])
    assert sum(charged[:30]) == 1 and sum(charged[30:]) == 1


def test_unknown_collision_rule_is_refused():
    with pytest.raises(ValueError, match="collision_rule"):
        NavigationEnv(collision_rule="sometimes")


def test_no_penalty_when_just_apart():
    env = NavigationEnv(num_agents=2)
    env.reset(options={"robot_positions": [[0.0, 0.0], [2 * R + 1e-4, 0.0]]})
    for _ in range(10):
        _, _, _, _, infos = env.step(_still(env))
        assert infos["robot1"][COLLISIONS_KEY] == 0 and infos["robot2"][COLLISIONS_KEY] == 0
    np.testing.assert_array_equal(env.snapshot().robot_positions, [[0.0, 0.0], [2 * R + 1e-4, 0.0]])


def test_penalty_is_exactly_overlap_with_one_substep():
    """With one substep pymunk tests contacts at exactly the positions the step ends on."""
    env = NavigationEnv(num_agents=5, half_extent=0.7, substeps=1, max_steps=200)
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    fired = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        p = env.snapshot().robot_positions
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(5) * 10
        for i in range(5):
            assert infos[f"robot{i + 1}"][COLLISIONS_KEY] == int((d[i] < 2 * R).sum())
            fired += infos[f"robot{i + 1}"][COLLISIONS_KEY]
    assert fired > 10  # the crowded room did produce contacts


def test_head_on_robots_are_flicked_apart_and_penalised_exactly_while_touching():
    env = NavigationEnv(num_agents=2, substeps=1)
    env.reset(options={"robot_positions": [[-0.5, 0.0], [0.5, 0.0]]})
    contacts, gaps = [], []
    for step in range(40):
        drive = {0: (1.0, 0.0), 1: (-1.0, 0.0)} if step < 8 else {}
        _, _, _, _, infos = env.step(_push(env, drive))
        p = env.snapshot().robot_positions
        contacts.append(infos["robot1"][COLLISIONS_KEY])
        gaps.append(float(np.linalg.norm(p[0] - p[1])))
        assert infos["robot2"][COLLISIONS_KEY] == contacts[-1]
    assert contacts == [int(g < 2 * R) for g in gaps]
    first = contacts.index(1)
    assert first > 0 and 0 in contacts[first:]  # they touched, then bounced apart
    assert gaps[-1] > 2 * R


def test_walls_contain_robots():
    env = NavigationEnv(num_agents=3, max_steps=50)
    env.reset(seed=1)
    deepest = 0.0
    for _ in range(50):
        env.step(_push(env, {0: (1.0, 1.0), 1: (-1.0, 0.3), 2: (0.0, -1.0)}))
        deepest = max(deepest, np.abs(env.snapshot().robot_positions).max() - (1.0 - R))
    # contacts are found after the fact, so a robot at top speed (2 m/s) sinks at most one substep in
    assert 0.0 < deepest <= 2.0 * env.dt / env.substeps
    pressed = env.snapshot().robot_positions
    assert np.abs(pressed[2, 1] + (1.0 - R)) < 0.01  # robot3 rests against the bottom wall


def test_velocity_decays_like_mpe_damping():
    env = NavigationEnv(num_agents=1, num_targets=1)
    env.reset(options={"robot_positions": [[-0.5, 0.0]]})
    env.step(_push(env, {0: (1.0, 0.0)}))
    speeds = []
    for _ in range(4):
        env.step(_still(env))
        speeds.append(env.snapshot().robot_velocities[0, 0])
    ratios = np.array(speeds[1:]) / np.array(speeds[:-1])
    np.testing.assert_allclose(ratios, 0.75, rtol=1e-9)


def test_terminal_speed_and_max_speed():
    free = NavigationEnv(num_agents=1, half_extent=20.0, max_steps=40)
    free.reset(options={"robot_positions": [[-19.0, 0.0]]})
    for _ in range(40):
        free.step(_push(free, {0: (1.0, 0.0)}))
    # v = 0.75 v + a dt, summed over substeps: close to MPE's 5 * 0.1 / 0.25 = 2 m/s
    assert 1.7 < free.snapshot().robot_velocities[0, 0] < 2.1
    capped = NavigationEnv(num_agents=1, half_extent=20.0, max_speed=0.5)
    capped.reset(options={"robot_positions": [[-19.0, 0.0]]})
    for _ in range(20):
        capped.step(_push(capped, {0: (1.0, 1.0)}))
        assert np.linalg.norm(capped.snapshot().robot_velocities[0]) <= 0.5 + 1e-12


def test_out_of_range_actions_are_clipped():
    def final(action):
        env = NavigationEnv(num_agents=2)
        env.reset(seed=9)
        for _ in range(10):
            env.step(_push(env, {0: action, 1: (-0.2, 0.4)}))
        return env.snapshot().robot_positions

    np.testing.assert_array_equal(final((7.0, -3.0)), final((1.0, -1.0)))
    env = NavigationEnv(num_agents=1)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step({"robot1": np.array([np.nan, 0.0])})


def test_idle_velocities_are_flushed_to_exact_zero():
    env = NavigationEnv(num_agents=1, half_extent=5.0, max_steps=300)
    env.reset(options={"robot_positions": [[0.0, 0.0]]})
    env.step(_push(env, {0: (1.0, 1.0)}))
    for _ in range(200):
        env.step(_still(env))
    v = env.snapshot().robot_velocities
    assert (v == 0.0).all()


def test_observation_layout_and_values():
    env = NavigationEnv(num_agents=3)
    robots = [[0.1, 0.2], [-0.5, 0.4], [0.6, -0.7]]
    targets = [[0.0, 0.9], [-0.9, -0.9], [0.3, 0.3]]
    obs, _ = env.reset(options={"robot_positions": robots, "target_positions": targets})
    assert env.observation_layout() == [
        ("own_position", 2),
        ("own_velocity", 2),
        ("target_relative_positions", 6),
        ("other_robot_relative_positions", 4),
    ]
    p, t = np.array(robots), np.array(targets)
    o2 = obs["robot2"]
    np.testing.assert_allclose(o2[0:2], p[1])
    np.testing.assert_array_equal(o2[2:4], 0.0)
    np.testing.assert_allclose(o2[4:10], (t - p[1]).ravel(), atol=1e-6)
    np.testing.assert_allclose(o2[10:14], np.concatenate([p[0] - p[1], p[2] - p[1]]), atol=1e-6)
    obs, _, _, _, _ = env.step(_push(env, {1: (1.0, 0.0)}))
    np.testing.assert_allclose(obs["robot2"][2:4], env.snapshot().robot_velocities[1], atol=1e-6)
    assert obs["robot2"][2] > 0.0


def test_success_needs_every_target_covered_at_the_last_step():
    targets = [[0.5, 0.5], [-0.5, 0.5], [0.0, -0.5]]
    env = NavigationEnv(num_agents=3, max_steps=5)
    env.reset(options={"robot_positions": targets, "target_positions": targets})
    for step in range(5):
        _, _, terminations, truncations, infos = env.step(_still(env))
        assert infos["robot1"][SUCCESS_KEY]
        assert truncations["robot1"] == (step == 4) and not terminations["robot1"]
    assert env.agents == []
    env.reset(options={"robot_positions": [*targets[:2], [0.0, -0.5 + R + 0.01]], "target_positions": targets})
    _, _, _, _, infos = env.step(_still(env))
    assert not infos["robot1"][SUCCESS_KEY]


def test_truncation_after_fifty_steps():
    env = NavigationEnv()
    env.reset(seed=0)
    for step in range(1, 51):
        _, _, _, truncations, _ = env.step(_still(env))
        assert all(truncations.values()) == (step == 50)
    assert env.agents == []


def test_spawn_keeps_robots_apart_and_rejects_impossible_rooms():
    env = NavigationEnv(num_agents=8)
    for seed in range(20):
        env.reset(seed=seed)
        p = env.snapshot().robot_positions
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(8)
        assert d.min() > 2 * R
    with pytest.raises(ValueError, match="enlarge half_extent"):
        NavigationEnv(num_agents=32).reset(seed=0)


def test_bad_reset_options_are_rejected():
    env = NavigationEnv(num_agents=2)
    with pytest.raises(ValueError):
        env.reset(options={"robot_positions": [[0.0, 0.0]]})
    with pytest.raises(ValueError, match="inside the walls"):
        env.reset(options={"robot_positions": [[0.0, 0.0], [0.9, 0.0]]})
