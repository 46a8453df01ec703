"""The world's action rules, without ROS: what is used, clipped or rejected, and when lockstep may step."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from tdec_sim.core.action_gate import ActionGate

BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_lockstep_completes_only_when_every_robot_answered_the_current_step() -> None:
    gate = ActionGate((1, 2, 3), BOX)
    gate.open(episode=0, step=4)
    assert gate.offer(1, 0, 4, np.array([0.1, 0.2])) == "accepted"
    assert gate.offer(2, 0, 4, np.array([0.0, 0.0])) == "accepted"
    assert not gate.complete and gate.missing() == [3]
    actions, missing = gate.take()
    assert missing == [3]
    np.testing.assert_array_equal(actions[3], [0.0, 0.0])
    np.testing.assert_allclose(actions[1], [0.1, 0.2], rtol=1e-6)
    assert gate.offer(3, 0, 4, np.array([0.5, 0.5])) == "accepted"
    assert gate.complete


def test_invalid_actions_are_rejected_by_reason_and_out_of_range_is_clipped() -> None:
    gate = ActionGate((1, 2), BOX)
    gate.open(episode=2, step=3)
    assert gate.offer(1, 2, 3, np.array([np.nan, 0.0])) == "not_finite"
    assert gate.offer(1, 2, 3, np.array([np.inf, 0.0])) == "not_finite"
    assert gate.offer(1, 2, 3, np.array([0.0, 0.0, 0.0])) == "wrong_length"
    assert gate.offer(1, 2, 2, np.array([0.0, 0.0])) == "stale"
    assert gate.offer(1, 1, 3, np.array([0.0, 0.0])) == "stale"
    assert gate.offer(1, 2, 4, np.array([0.0, 0.0])) == "future"
    assert gate.offer(1, 3, 0, np.array([0.0, 0.0])) == "future"
    assert gate.offer(7, 2, 3, np.array([0.0, 0.0])) == "unknown_robot"
    assert gate.missing() == [1, 2], "no rejected action may occupy a robot's slot"
    assert gate.offer(1, 2, 3, np.array([3.0, -0.5])) == "clipped"
    assert gate.offer(1, 2, 3, np.array([0.9, 0.9])) == "duplicate"
    np.testing.assert_array_equal(gate.take()[0][1], [1.0, -0.5])
    assert gate.counts["not_finite"] == 2 and gate.counts["duplicate"] == 1


def test_discrete_actions_need_one_integral_in_range_index_and_zero_means_wait() -> None:
    gate = ActionGate((1, 2), spaces.Discrete(5))
    gate.open(0, 0)
    assert gate.offer(1, 0, 0, np.array([2.5])) == "bad_index"
    assert gate.offer(1, 0, 0, np.array([5.0])) == "bad_index"
    assert gate.offer(1, 0, 0, np.array([1.0, 2.0])) == "wrong_length"
    assert gate.offer(1, 0, 0, np.array([3.0])) == "accepted"
    actions, missing = gate.take()
    assert (int(actions[1]), int(actions[2]), missing) == (3, 4, [2])


def test_realtime_keeps_the_latest_action_across_steps_and_refuses_older_ones() -> None:
    gate = ActionGate((1,), BOX, latest_wins=True)
    gate.open(0, 5)
    assert gate.offer(1, 0, 5, np.array([0.5, 0.0])) == "accepted"
    gate.open(0, 6)
    np.testing.assert_array_equal(gate.take()[0][1], [0.5, 0.0])
    assert gate.offer(1, 0, 4, np.array([0.0, 0.0])) == "stale"
    gate.drop(1)
    assert gate.take()[1] == [1], "a dropped robot (watchdog) gets the zero action"


def test_the_most_specific_reason_is_given_before_the_timing() -> None:
    gate = ActionGate((1, 2), BOX)
    gate.open(episode=5, step=7)
    # `ros2 topic pub` with a default header (episode 0, step 0) and a wrong length: the length is what is wrong.
    assert gate.offer(1, 0, 0, np.array([0.1])) == "wrong_length"
    assert gate.offer(1, 0, 0, np.array([np.nan, 0.0])) == "not_finite"
    assert gate.offer(1, 0, 0, np.array([0.1, 0.1])) == "stale"
    assert gate.offer(1, 5, 7, np.array([0.1, 0.1])) == "accepted"
    assert gate.offer(1, 5, 7, np.array([0.1])) == "wrong_length", "a malformed repeat is malformed first"


def test_realtime_refuses_an_action_older_than_its_max_age() -> None:
    gate = ActionGate((1,), BOX, latest_wins=True, max_age=5)
    gate.open(episode=0, step=20)
    assert gate.offer(1, 0, 14, np.array([0.1, 0.1])) == "stale", "6 steps old: a queue replayed after a stop"
    assert gate.offer(1, 0, 15, np.array([0.1, 0.1])) == "accepted"
