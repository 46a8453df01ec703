"""A robot's own stack rebuilds the walls world's observation: from the map, odometry, the targets and its own
laser scan (MapObserver, what the deploy node runs), exactly as the world builds it."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.maps import MapError
from tdec_sim.core.scan import Scanner
from tdec_sim.core.scenarios import make_env
from tdec_sim.core.scenarios.obstacles import MapObserver, shipped_map


def test_the_observation_from_map_odometry_targets_and_own_scan_is_the_worlds() -> None:
    """Holonomic robots never turn, so their LaserScan's beams are the observation's map-aligned beams: exact."""
    env = make_env("obstacles", map=str(shipped_map("rooms")))
    observer = MapObserver(env.robot_radius, env.num_beams, env.scan_range, env.nearest_targets, env.nearest_peers)
    obs, _ = env.reset(seed=11)
    observer.set_map(env.world.occupancy)
    rng = np.random.default_rng(11)
    scanner = env.world.scanner
    for _ in range(12):
        snap, scans = env.snapshot(), env.laser_scans()  # each robot's LaserScan, in its own frame
        for i, agent in enumerate(env.possible_agents):
            ranges = np.where(scans.hit[i], scans.ranges[i], np.inf)
            mine = observer.observe(i, snap.robot_positions, snap.robot_velocities, snap.robot_headings,
                                    snap.target_positions, ranges, scanner.angle_min, scanner.angle_increment, 0.0,
                                    scanner.range_max)
            np.testing.assert_array_equal(mine, obs[agent])
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})


@pytest.mark.parametrize("drive", ["holonomic", "differential"])
def test_a_360_beam_laser_gives_the_trained_beams_but_where_a_beam_grazes_an_edge(drive: str) -> None:
    """A TurtleBot's LDS (360 beams, 3.5 m) on a turning robot: each map-aligned beam of the observation reads the
    real beam nearest its direction (within half a degree), so it reads the world's range but where that half
    degree takes it past a wall's edge (a door, a corner: then it may read the wall behind). Every other block
    of the observation is the world's exactly."""
    env = make_env("obstacles", map=str(shipped_map("warehouse")), drive=drive)
    obs, _ = env.reset(seed=4)
    observer = MapObserver(env.robot_radius, env.num_beams, env.scan_range, env.nearest_targets, env.nearest_peers)
    observer.set_map(env.world.occupancy)
    lds = Scanner(env.world.occupancy, 360, 3.5)
    rng = np.random.default_rng(4)
    k, near = env.num_beams, []
    for _ in range(10):
        snap = env.snapshot()
        real = lds.scan(snap.robot_positions, env.robot_radius, snap.robot_headings)
        for i, agent in enumerate(env.possible_agents):
            mine = observer.observe(i, snap.robot_positions, snap.robot_velocities, snap.robot_headings,
                                    snap.target_positions, np.where(real.hit[i], real.ranges[i], np.inf),
                                    lds.angle_min, lds.angle_increment, 0.0, 3.5)
            np.testing.assert_array_equal(mine[k:], obs[agent][k:])
            near.append(np.abs(mine[:k] - obs[agent][:k]) <= 2 * env.world.occupancy.resolution)
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
    assert np.mean(near) >= 0.9, f"only {np.mean(near):.1%} of the beams read the world's range to two cells"


def test_without_a_map_the_observer_says_what_it_needs():
    observer = MapObserver(0.15, 32, 3.5, 4, 4)
    with pytest.raises(MapError, match="no map yet"):
        observer.observe(0, np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.ones(32), -np.pi,
                         2 * np.pi / 32, 0.0, 3.5)
