"""O, the world with walls: one observation size for every team, the pure observation function, contact with
walls charged at its onset, the free-space distance in the reward, the shipped maps, and bad maps refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tdec_sim.core.maps import OCCUPIED, MapError, OccupancyMap, save_map
from tdec_sim.core.scenarios import make_env
from tdec_sim.core.scenarios.obstacles import (
    PEER_FIELDS,
    TARGET_FIELDS,
    ObstacleEnv,
    obstacle_observations,
    shipped_map,
)


def room_map(tmp_path: Path, name: str = "room") -> str:
    """A 3 m x 2 m room (origin (0, 0)) with a wall up from the floor to y = 1.3 m, walls all round.

    The wall's right face is flat at x = 1.6 m; its left face steps from x = 1.45 m (below y = 1 m) to 1.5 m,
    so it is two boxes, and a robot sliding up its right face crosses from one box onto the other."""
    cells = np.zeros((40, 60), np.int8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    cells[:20, 29:32] = OCCUPIED
    cells[20:26, 30:32] = OCCUPIED
    save_map(OccupancyMap(cells, 0.05, (0.0, 0.0, 0.0)), tmp_path / f"{name}.yaml")
    return str(tmp_path / f"{name}.yaml")


def test_the_observation_has_one_size_for_every_team_and_declares_its_blocks() -> None:
    sizes = set()
    for n, m in ((1, 1), (2, 3), (4, 4), (8, 8), (6, 2)):
        env = make_env("obstacles", num_agents=n, num_targets=m)
        obs, _ = env.reset(seed=n)
        layout = env.observation_layout()
        assert [name for name, _ in layout] == ["scan", "own_velocity", "own_heading", "nearest_targets",
                                                "nearest_peers"]
        assert sum(size for _, size in layout) == obs["robot1"].shape[0]
        sizes.add(obs["robot1"].shape[0])
    assert sizes == {32 + 4 + 4 * len(TARGET_FIELDS) + 4 * len(PEER_FIELDS)}


def test_the_world_builds_its_observation_with_the_pure_function_a_deploy_node_calls() -> None:
    env = make_env("obstacles", num_agents=5, num_targets=3, drive="differential")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
    snap = env.snapshot()
    scans = env.world.scanner.ranges(snap.robot_positions, snap.robot_radius)
    rebuilt = obstacle_observations(env.distance_fields, snap.robot_positions, snap.robot_velocities,
                                    snap.robot_headings, scans, env.nearest_targets, env.nearest_peers)
    np.testing.assert_array_equal(rebuilt, np.stack([obs[a] for a in env.possible_agents]))
    heading = rebuilt[:, 34:36]
    np.testing.assert_allclose(heading, np.stack([np.cos(snap.robot_headings), np.sin(snap.robot_headings)], 1),
                               atol=1e-6)
    masks = rebuilt[:, 36:36 + 4 * 7].reshape(5, 4, 7)[:, :, 6]
    np.testing.assert_array_equal(masks, [[1, 1, 1, 0]] * 5)  # three targets, the fourth record padded


def test_the_nearest_targets_are_nearest_along_free_space_with_the_others_distance(tmp_path: Path) -> None:
    env = ObstacleEnv(num_agents=2, num_targets=2, map=room_map(tmp_path))
    # target 1 just behind the wall (near in a straight line), target 2 further on the robot's own side
    obs, _ = env.reset(seed=0, options={"robot_positions": [[1.2, 0.4], [0.4, 1.6]],
                                        "target_positions": [[1.9, 0.4], [0.4, 0.4]]})
    first = obs["robot1"][36:43]
    assert first[0:2] == pytest.approx([-0.8, 0.0], abs=1e-6)  # target 2 comes first though 0.1 m further
    assert first[2] == pytest.approx(0.8, abs=0.02)
    assert first[5] == pytest.approx(1.2, abs=0.03)  # robot 2's distance to it
    second = obs["robot1"][43:50]
    assert second[2] > 2.0  # up over the wall's top (y 1.3 + 0.15) and down again, not 0.7 m through it


def test_the_reward_pays_the_way_round_the_wall_not_the_straight_line(tmp_path: Path) -> None:
    env = ObstacleEnv(num_agents=1, num_targets=1, map=room_map(tmp_path))
    env.reset(seed=0, options={"robot_positions": [[1.2, 0.4]], "target_positions": [[1.9, 0.4]]})
    _, rewards, _, _, infos = env.step({"robot1": np.zeros(2)})
    straight = 0.7
    assert -rewards["robot1"] > straight + 1.3
    assert infos["robot1"]["reward_vector"].shape == (1,)


def drive(env: ObstacleEnv, action: list[float], steps: int) -> list[int]:
    return [env.step({a: np.array(action) for a in env.possible_agents})[4]["robot1"]["collisions"]
            for _ in range(steps)]


def test_a_robot_pressing_against_a_wall_pays_once_at_the_onset(tmp_path: Path) -> None:
    env = ObstacleEnv(num_agents=1, num_targets=1, map=room_map(tmp_path), robot_elasticity=0.0, max_steps=100)
    env.reset(seed=0, options={"robot_positions": [[1.0, 0.5]], "target_positions": [[0.5, 1.5]]})
    contacts = drive(env, [1.0, 0.0], 30)  # into the wall's face at x = 1.45 and held there
    assert sum(contacts) == 1 and contacts[0] == 0
    x = env.snapshot().robot_positions[0, 0]
    assert x == pytest.approx(1.45 - 0.15, abs=0.01)  # it stopped at the wall, to the pymunk slop


def test_sliding_from_one_wall_box_onto_the_next_is_not_a_new_contact(tmp_path: Path) -> None:
    env = ObstacleEnv(num_agents=1, num_targets=1, map=room_map(tmp_path), robot_elasticity=0.0, max_steps=100)
    env.reset(seed=0, options={"robot_positions": [[1.9, 0.3]], "target_positions": [[2.5, 1.5]]})
    assert len(env.world.rectangles) >= 6  # the wall is two boxes (and the room's four walls)
    contacts = drive(env, [-1.0, 0.0], 10) + drive(env, [-1.0, 0.5], 12)  # press on, then slide up past y = 1.0
    assert 1.05 < env.snapshot().robot_positions[0, 1] < 1.3
    assert sum(contacts) == 1


def test_the_shipped_maps_hold_eight_robots_and_eight_targets() -> None:
    for name in ("warehouse", "rooms"):
        env = make_env("obstacles", num_agents=8, map=str(shipped_map(name)))
        env.reset(seed=0)
        snap = env.snapshot()
        assert snap.occupancy.resolution == 0.05
        assert env.world.free_space.reaches(np.concatenate([snap.robot_positions, snap.target_positions])).all()
        assert np.abs(snap.robot_positions).max() <= snap.half_extent


def test_each_bad_map_input_is_one_line_of_map_error(tmp_path: Path) -> None:
    def refused(match: str, **kwargs: object) -> None:
        with pytest.raises(MapError, match=match) as info:
            ObstacleEnv(**kwargs)
        assert "\n" not in str(info.value)

    refused("does not exist", map=str(tmp_path / "missing.yaml"))
    walls = tmp_path / "walls.yaml"
    save_map(OccupancyMap(np.full((20, 20), OCCUPIED, np.int8), 0.05), walls)
    refused("no free space for a robot", map=str(walls))
    refused(r"holds only \d+ robots .* not 60", map=room_map(tmp_path), num_agents=60)
    env = ObstacleEnv(num_agents=1, map=room_map(tmp_path))
    with pytest.raises(MapError, match=r"target 1 at .* cannot be reached"):
        env.reset(seed=0, options={"target_positions": [[1.52, 0.5]]})  # inside the wall
    with pytest.raises(ValueError, match="half_extent"):
        ObstacleEnv(half_extent=2.0)


def test_a_bad_map_change_keeps_the_map_the_world_had(tmp_path: Path) -> None:
    env = ObstacleEnv(num_agents=2, map=room_map(tmp_path))
    env.reset(seed=0)
    before = env.world.occupancy
    with pytest.raises(MapError, match="does not exist"):
        env.change_map(str(tmp_path / "missing.yaml"))
    env.reset(seed=1)
    assert env.world.occupancy is before
    env.change_map(room_map(tmp_path, "other"))
    assert env.world.occupancy is before  # a good change waits for the next episode
    env.reset(seed=2)
    assert env.world.occupancy is not before


def test_unicycle_scans_turn_with_the_robot() -> None:
    env = make_env("obstacles", num_agents=2, drive="differential")
    env.reset(seed=5, options={"robot_headings": [math.pi / 2, 0.0]})
    turned = env.laser_scans().ranges[0]
    aligned = env.world.scanner.ranges(env.snapshot().robot_positions, env.robot_radius)[0]
    # robot 1 faces +y: its beam at robot angle -pi/2 (index 8 of 32) is the map's beam at angle 0 (index 16)
    assert turned[8] == pytest.approx(aligned[16], abs=1e-9)
