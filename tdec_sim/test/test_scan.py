"""The laser scan reads the distance to a known wall to the cell size, sees other robots, and a real LaserScan
resamples to the observation's map-aligned beams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tdec_sim.core.maps import OCCUPIED, OccupancyMap
from tdec_sim.core.scan import Scanner, beam_angles, resample_scan

RES = 0.05


def wall_ahead() -> OccupancyMap:
    """A free 6 m x 4 m floor (origin (0, 0)) whose cells from x = 5 m on are wall."""
    cells = np.zeros((80, 120), np.int8)
    cells[:, 100:] = OCCUPIED
    return OccupancyMap(cells, RES, (0.0, 0.0, 0.0))


def expected_ranges(x: float, y: float, angles: np.ndarray, range_max: float) -> np.ndarray:
    """Distance from (x, y) along each angle to the wall at x = 5 or the map's border."""
    out = []
    for a in angles:
        c, s = math.cos(a), math.sin(a)
        hits = [((5.0 if c > 0 else 0.0) - x) / c] if abs(c) > 1e-9 else []
        hits += [((4.0 if s > 0 else 0.0) - y) / s] if abs(s) > 1e-9 else []
        out.append(min(min(hits), range_max))
    return np.array(out)


@pytest.mark.parametrize("heading", [0.0, 0.4])
def test_the_beams_facing_a_known_wall_read_its_distance_to_the_cell_size(heading: float) -> None:
    scanner = Scanner(wall_ahead(), num_beams=32, range_max=3.5)
    x, y = 2.23, 2.07  # 2.77 m from the wall face, off the cell centres
    result = scanner.scan(np.array([[x, y]]), 0.15, np.array([heading]))
    angles = heading + scanner.angles
    facing = np.abs(np.angle(np.exp(1j * angles))) <= math.pi / 4  # beams within 45 degrees of the wall's normal
    assert facing.sum() >= 8
    expected = expected_ranges(x, y, angles, 3.5)
    np.testing.assert_allclose(result.ranges[0, facing], expected[facing], atol=RES)
    np.testing.assert_allclose(result.ranges[0], expected, atol=RES)  # and the border beams too
    assert (result.robot == -1).all()
    assert result.hit[0, facing].all()


def test_beams_start_at_minus_pi_and_turn_counter_clockwise() -> None:
    angles = beam_angles(32)
    assert angles[0] == -math.pi and angles[16] == pytest.approx(0.0) and np.all(np.diff(angles) > 0)
    scanner = Scanner(wall_ahead(), 32, 3.5)
    assert scanner.angle_increment == pytest.approx(2 * math.pi / 32)
    assert scanner.angle_max == pytest.approx(math.pi - 2 * math.pi / 32)


def test_another_robot_is_seen_as_a_disc_and_named() -> None:
    scanner = Scanner(wall_ahead(), 32, 3.5)
    positions = np.array([[2.0, 2.0], [3.0, 2.0]])
    result = scanner.scan(positions, 0.15)
    ahead = 16  # angle 0: along +x
    assert result.ranges[0, ahead] == pytest.approx(1.0 - 0.15)  # to the other robot's near side
    assert result.robot[0, ahead] == 1 and result.robot[1, 0] == 0  # robot 2 sees robot 1 behind it (angle -pi)
    assert result.ranges[1, ahead] == pytest.approx(2.0, abs=RES)  # robot 2 sees the wall
    np.testing.assert_array_equal(scanner.ranges(positions, 0.15), result.ranges)


def test_nothing_within_range_reads_range_max_and_no_hit() -> None:
    open_floor = OccupancyMap(np.zeros((200, 200), np.int8), RES, (-5.0, -5.0, 0.0))
    result = Scanner(open_floor, 16, 3.5).scan(np.array([[0.0, 0.0]]), 0.15)
    assert (result.ranges == 3.5).all() and not result.hit.any()


def test_a_real_laserscan_resamples_to_the_map_aligned_beams() -> None:
    """A 360-beam scan in the robot's frame at heading 30 degrees, beam b reading b / 100 m (b in degrees
    from -180): map-aligned beam k at angle phi reads the real beam at phi - 30 degrees."""
    real = np.arange(360) / 100.0
    real[5] = np.inf  # no return
    heading = math.radians(30.0)
    ours = resample_scan(real, -math.pi, math.radians(1.0), 0.12, 3.5, heading, 8, 3.5)
    wanted_degrees = np.degrees(beam_angles(8)) - 30.0
    index = np.rint(wanted_degrees + 180.0).astype(int) % 360
    expected = np.where(real[index] >= 0.12, np.minimum(real[index], 3.5), 3.5)
    np.testing.assert_allclose(ours, expected)
    # one map-aligned beam at -pi seen from heading -5 degrees is the real beam at -175 degrees: no return
    assert resample_scan(real, -math.pi, math.radians(1.0), 0.12, 3.5, math.radians(-5.0), 1, 3.5)[0] == 3.5
