"""Target velocities from stamped positions: finite differences, and what bad arrays get."""

from __future__ import annotations

import numpy as np
import pytest

from tdec_sim.core.target_velocity import TargetVelocityEstimator

VELOCITIES = np.array([[0.5, 0.0], [-0.3, 0.4]])


def positions(t: float) -> np.ndarray:
    return np.array([[0.0, 0.0], [0.2, -0.1]]) + t * VELOCITIES


def test_velocities_are_the_finite_difference_over_the_stamps_once_two_arrays_came():
    stream = TargetVelocityEstimator(max_speed=5.0, max_age=1.0)
    assert stream.update(10.0, positions(10.0), now=10.0) == "" and stream.velocities is None
    assert stream.update(10.25, positions(10.25), now=10.3) == ""  # irregular spacing: the stamps count
    np.testing.assert_allclose(stream.velocities, VELOCITIES, atol=1e-12)
    assert stream.counts["accepted"] == 2


@pytest.mark.parametrize(("stamp", "now", "reason"), [(10.1, 10.2, "duplicate"), (10.05, 10.2, "reordered"),
                                                      (10.3, 11.5, "stale")])
def test_a_duplicate_reordered_or_stale_array_is_rejected_and_the_last_estimate_kept(stamp, now, reason):
    stream = TargetVelocityEstimator(max_speed=5.0, max_age=1.0)
    stream.update(10.0, positions(10.0), now=10.0)
    stream.update(10.1, positions(10.1), now=10.1)
    assert stream.update(stamp, np.full((2, 2), 9.0), now=now) == reason
    assert stream.counts[reason] == 1 and stream.stamp == 10.1
    np.testing.assert_allclose(stream.positions, positions(10.1))
    np.testing.assert_allclose(stream.velocities, VELOCITIES, atol=1e-9)


def test_a_jumping_target_takes_its_new_place_and_keeps_its_last_velocity():
    stream = TargetVelocityEstimator(max_speed=2.0)
    stream.update(0.0, positions(0.0), now=0.0)
    stream.update(0.1, positions(0.1), now=0.1)
    teleported = positions(0.2)
    teleported[1] = [0.9, 0.9]  # a new episode's target
    assert stream.update(0.2, teleported, now=0.2) == "jump" and stream.counts["jump"] == 1
    np.testing.assert_allclose(stream.positions, teleported)
    np.testing.assert_allclose(stream.velocities, VELOCITIES, atol=1e-9)


def test_a_restarted_clock_starts_the_estimate_again_instead_of_rejecting_everything():
    stream = TargetVelocityEstimator(max_speed=5.0, max_age=1.0)
    stream.update(50.0, positions(0.0), now=50.0)
    stream.update(50.1, positions(0.1), now=50.1)
    assert stream.update(0.0, positions(0.0), now=50.1) == ""  # our clock has not seen the restart yet
    assert stream.counts["restart"] == 1 and stream.velocities is None
    stream.update(0.1, positions(0.1), now=0.1)
    np.testing.assert_allclose(stream.velocities, VELOCITIES, atol=1e-9)


def test_a_different_number_of_targets_starts_again():
    stream = TargetVelocityEstimator(max_speed=5.0)
    stream.update(0.0, positions(0.0), now=0.0)
    stream.update(0.1, positions(0.1), now=0.1)
    assert stream.update(0.2, np.zeros((3, 2)), now=0.2) == "" and stream.velocities is None
    assert stream.counts["count"] == 1
