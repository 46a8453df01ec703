"""The lockstep world's stepping rules, headless: the flow control against its trainer and the action deadline."""

from __future__ import annotations

import pytest

from tdec_sim.core.stepping import GRANT, TRAINER_LAG, CommandWatchdog, FlowControl, StepDeadline


def test_without_a_trainer_the_world_never_holds():
    flow = FlowControl(max_lag=10)
    flow.watch(progress_publishers=0, grant_publishers=0, steps_done=500)
    assert flow.lag(500) == 0 and flow.hold_reason(500) is None


def test_a_trainer_counts_from_its_first_report_and_holds_beyond_the_lag():
    flow = FlowControl(max_lag=10)
    flow.watch(1, 0, steps_done=30)  # connects at step 30: the steps before never reach it
    assert flow.lag(35) == 5 and flow.hold_reason(35) is None
    assert flow.on_progress(0, steps_done=37), "the first report is its join"
    assert flow.lag(47) == 10 and flow.hold_reason(47) is None
    assert flow.hold_reason(48) == TRAINER_LAG
    assert not flow.on_progress(5, steps_done=48), "a later, larger count is progress, not a join"
    assert flow.hold_reason(48) is None and flow.hold_reason(52) is None and flow.hold_reason(53) == TRAINER_LAG


def test_a_count_that_falls_is_a_restarted_trainer_counted_from_now():
    flow = FlowControl(max_lag=10)
    flow.watch(1, 0, 0)
    flow.on_progress(0, 0)
    flow.on_progress(200, 205)
    assert flow.on_progress(3, steps_done=300), "a smaller count: a new trainer replaced the old one's publisher"
    assert flow.lag(300) == 0


def test_a_new_progress_publisher_restarts_the_count_even_within_the_old_ones_lease():
    flow = FlowControl(max_lag=10)
    flow.watch(1, 0, 0)
    flow.on_progress(0, 0)
    flow.on_progress(100, 105)
    flow.watch(2, 0, steps_done=120)  # a second trainer while the stopped one's publisher lingers
    assert flow.lag(125) == 5 and not flow.reported


def test_an_on_policy_grant_holds_once_its_steps_are_taken_and_is_forgotten_with_its_trainer():
    flow = FlowControl(max_lag=200)
    flow.watch(1, 1, 0)
    flow.on_progress(0, 0)
    flow.on_grant(30, steps_done=4)
    assert flow.hold_reason(33) is None and flow.hold_reason(34) == GRANT
    flow.watch(1, 0, 34)  # the granting trainer is gone
    assert flow.hold_reason(34) is None


def test_max_lag_zero_turns_the_flow_control_off():
    flow = FlowControl(max_lag=0)
    flow.watch(1, 1, 0)
    flow.on_progress(0, 0)
    flow.on_grant(1, 0)
    assert flow.hold_reason(10_000) is None


def test_the_deadline_counts_only_the_seconds_the_world_ran():
    deadline = StepDeadline(period=0.1)
    deadline.open(100.0)
    for k in range(1, 10):
        assert not deadline.check(100.0 + 0.1 * k, timeout=1.0)
    assert deadline.check(101.05, timeout=1.0), "after a second of running time the step times out"

    deadline.open(200.0)
    assert not deadline.check(200.1, timeout=1.0)
    # The world itself paused 1.5 s (no timer ran): that pause is not the agents' lateness.
    assert not deadline.check(201.6, timeout=1.0)
    assert deadline.stalled == pytest.approx(1.5)
    # 0.1 s ran before the pause; the rest of the second runs after it.
    assert not any(deadline.check(t, timeout=1.0) for t in (201.7, 202.0, 202.3, 202.45))
    assert deadline.check(202.55, timeout=1.0), "its running time counts on after the pause"


def test_a_silent_robot_still_times_out_while_the_world_runs():
    deadline = StepDeadline(period=0.2)
    deadline.open(0.0)
    ticks = [0.2 * k for k in range(1, 8)]
    assert [deadline.check(t, timeout=1.0) for t in ticks] == [False] * 5 + [True, True]
    assert deadline.stalled == 0.0


def test_the_watchdog_zeroes_a_robot_only_once_its_commands_are_older_than_the_timeout():
    watchdog = CommandWatchdog(timeout=0.5)
    assert watchdog.silent((1, 2), now=10.0) == [1, 2], "a robot that never sent a command gets none"
    watchdog.heard(1, 10.0)
    watchdog.heard(2, 9.4)
    assert watchdog.silent((1, 2), now=10.2) == [2]
    assert watchdog.silent((1, 2), now=10.6) == [1, 2]
    watchdog.heard(2, 10.6)
    assert watchdog.silent((1, 2), now=10.7) == [1]
