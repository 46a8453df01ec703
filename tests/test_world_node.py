"""The world node over real DDS, in its own OS process: what it publishes and which actions it takes."""

from __future__ import annotations

import array
import math
import re
from collections.abc import Callable
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from nav_msgs.msg import Odometry

from harness import Probe, settled_hold
from tdec_msgs.msg import Action, EpisodeStats, Observation, RewardVector, WorldStatus
from tdec_sim.ros.plumbing import STATE_QOS, STATS_QOS, STATUS_QOS, TRAINING_QOS


def world_args(config: str, **overrides: object) -> list[str]:
    params = Path(get_package_share_directory("tdec_sim")) / "config" / config
    args = ["--ros-args", "--params-file", str(params)]
    for key, value in overrides.items():
        args += ["-p", f"{key}:={str(value).lower() if isinstance(value, bool) else value}"]
    return args


ActionRule = list[float] | Callable[[Observation], list[float]]


class FakeAgents:
    """Stands in for the agent nodes: answers each observation of the chosen robots with an action."""

    def __init__(self, probe: Probe, num_robots: int, action: ActionRule) -> None:
        self.probe = probe
        self.action = action
        self.answering = set(range(1, num_robots + 1))
        self.unanswered: list[Observation] = []
        self.pubs = {rid: probe.node.create_publisher(Action, f"/robot{rid}/action", TRAINING_QOS)
                     for rid in range(1, num_robots + 1)}
        for rid in self.pubs:
            probe.collect(Observation, f"/robot{rid}/observation", on_message=self._on_observation)
            probe.collect(RewardVector, f"/robot{rid}/reward")
            probe.collect(Odometry, f"/robot{rid}/odom", qos=STATE_QOS)
        self.stats = probe.collect(EpisodeStats, "/world/episode_stats", qos=STATS_QOS)
        self.status = probe.collect(WorldStatus, "/world/status", qos=STATUS_QOS)

    def _on_observation(self, obs: Observation) -> None:
        if obs.done:
            return
        if obs.robot_id in self.answering:
            action = self.action(obs) if callable(self.action) else self.action
            self.send(obs.robot_id, obs.episode, obs.step, action)
        else:
            self.unanswered.append(obs)

    def send(self, robot_id: int, episode: int, step: int, data: list[float], claimed_id: int | None = None) -> None:
        msg = Action(robot_id=robot_id if claimed_id is None else claimed_id, episode=episode, step=step)
        msg.data = array.array("f", data)
        self.pubs[robot_id].publish(msg)

    def rewards(self, robot_id: int) -> list[RewardVector]:
        return self.probe.received[f"/robot{robot_id}/reward"]


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


@pytest.mark.parametrize(("config", "robots", "action"), [
    ("navigation.yaml", 3, [0.5, -0.5]),
    ("dynamic_targets.yaml", 4, [0.0, 1.0]),
    ("treasure_hunt.yaml", 2, [4.0]),
])
def test_world_starts_from_each_example_yaml_and_publishes_for_every_robot(processes, probe, config, robots, action):
    agents = FakeAgents(probe, robots, action)
    processes.ros2_run("tdec_sim", "world", *world_args(config))
    probe.spin_until(lambda: all(len(agents.rewards(r)) >= 5 for r in agents.pubs), 30, "5 rewards per robot")
    for rid in agents.pubs:
        assert probe.received[f"/robot{rid}/odom"], f"no odometry from robot {rid}"
        odom = probe.received[f"/robot{rid}/odom"][-1]
        assert (odom.header.frame_id, odom.child_frame_id) == ("world", f"robot{rid}/base_link")
        reward = agents.rewards(rid)[0]
        assert reward.robot_id == rid and reward.step == 0 and reward.episode == 0
        assert len(reward.rewards) == len(reward.task_names) > 0
        assert reward.total == pytest.approx(sum(reward.rewards))


def test_lockstep_starts_only_once_episode_stats_have_the_required_subscribers(processes, probe):
    agents = FakeAgents(probe, 3, [0.2, 0.1])  # one subscriber of /world/episode_stats
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", min_stats_subscribers=2))
    probe.spin_until(lambda: probe.publishers_matched("/world/episode_stats") > 0, 30, "the world's stats publisher")
    probe.spin_for(1.0)
    assert agents.rewards(1) == [], "the world stepped with one of two required stats subscribers"
    probe.node.create_subscription(EpisodeStats, "/world/episode_stats", lambda _: None, STATS_QOS)
    probe.spin_until(lambda: len(agents.rewards(1)) >= 3, 30, "the world to step once a second monitor subscribed")


def test_lockstep_waits_for_every_robot_before_stepping(processes, probe):
    agents = FakeAgents(probe, 3, [0.2, 0.1])
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", action_timeout=60.0))
    probe.spin_until(lambda: len(agents.rewards(1)) >= 3, 30, "the world to step")
    agents.answering.discard(3)
    probe.spin_until(lambda: bool(agents.unanswered), 10, "an observation robot 3 does not answer")
    held = agents.unanswered[-1]
    probe.spin_for(1.0)
    assert all(r.step < held.step for r in agents.rewards(1)), "the world stepped without robot 3's action"
    agents.send(3, held.episode, held.step, [0.0, 0.0])
    probe.spin_until(lambda: any(r.step == held.step for r in agents.rewards(1)), 10,
                     "the step once robot 3's action arrived")


def test_lockstep_timeout_zero_fills_a_silent_robot_and_counts_it(processes, probe):
    agents = FakeAgents(probe, 3, [0.3, 0.3])
    agents.answering.discard(2)
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation.yaml", action_timeout=0.1, first_action_timeout=0.1, episode_length=5, max_episodes=2))
    probe.spin_until(lambda: len(agents.stats) >= 2, 30, "two episodes despite a silent robot")
    assert [s.missing_actions for s in agents.stats] == [5, 5]
    assert [s.steps for s in agents.stats] == [5, 5]
    assert world.wait(10) == 0, "the world should exit cleanly after max_episodes"


def test_an_action_that_arrives_after_its_step_timed_out_is_refused_as_stale_and_counted(processes, probe):
    """Provoked: robot 2 answers each step only once the world has zero-filled it. The late action must never
    move the robot (the step is taken), is refused as stale, counted in EpisodeStats, and the world steps on."""
    agents = FakeAgents(probe, 3, [0.3, 0.3])
    agents.answering.discard(2)
    length = 4
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation.yaml", action_timeout=0.2, first_action_timeout=0.2, episode_length=length, max_episodes=1))
    for step in range(length):
        probe.spin_until(lambda s=step: any(r.step == s and r.action_missing for r in agents.rewards(2)), 30,
                         f"the world to zero-fill robot 2 at step {step}")
        agents.send(2, 0, step, [1.0, 1.0])  # after its step: too late
    probe.spin_until(lambda: len(agents.stats) >= 1, 30, "the episode's statistics")
    stats = agents.stats[0]
    assert (stats.steps, stats.missing_actions) == (length, length), "every step of robot 2 was zero-filled"
    # The last late action may reach a world that has finished its one episode: it counts the ones it saw.
    assert stats.rejected_actions >= length - 1, f"the late actions must be refused and counted: {stats}"
    assert world.wait(10) == 0
    assert re.search(r"rejected action of robot 2 \(episode 0 step 0; collecting episode 0 step [1-9]\): stale",
                     processes.log_of(world)), "the world says why it refused the late action"


def test_bad_actions_are_rejected_counted_and_the_world_keeps_stepping(processes, probe):
    agents = FakeAgents(probe, 3, [0.1, 0.0])
    agents.answering.discard(1)
    length = 6
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation.yaml", action_timeout=5.0, episode_length=length, max_episodes=1))
    bad_per_step = 0
    answered = 0
    while answered < length:
        probe.spin_until(lambda n=answered: len(agents.unanswered) > n, 20, f"observation {answered} of robot 1")
        obs = agents.unanswered[answered]
        ep, t = obs.episode, obs.step
        bad = [
            (ep, t, [math.nan, 0.0], None),  # not finite
            (ep, t, [math.inf, 0.0], None),
            (ep, t, [0.1, 0.2, 0.3], None),  # wrong length
            (ep, t, [0.0, 0.0], 2),  # claims to be robot 2 on robot 1's topic
            (ep, t + 3, [0.0, 0.0], None),  # future step
        ]
        for episode, step, data, claimed in bad:
            agents.send(1, episode, step, data, claimed_id=claimed)
        agents.send(1, ep, t, [5.0, -5.0])  # out of range: clipped, accepted
        flood = 0
        if t < length - 1:  # after the last step the world finishes: keep every reject in this episode
            flood = 20
            for _ in range(flood):
                agents.send(1, ep, t, [0.0, 0.0])  # duplicates (or stale once the step advanced)
            if t > 0:
                agents.send(1, ep, t - 1, [0.0, 0.0])  # stale
                flood += 1
        bad_per_step += len(bad) + flood
        answered += 1
    probe.spin_until(lambda: len(agents.stats) >= 1, 20, "the episode's statistics")
    stats = agents.stats[0]
    assert stats.steps == length, "the world must finish the episode despite bad input"
    assert stats.missing_actions == 0, "the valid action of every step must have been used"
    assert stats.rejected_actions == bad_per_step
    assert world.wait(10) == 0
    assert "rejected action of robot_id 2 on robot1/action, which takes robot_id 1" in processes.log_of(world)


def test_realtime_watchdog_stops_a_robot_whose_actions_stop(processes, probe):
    # Push back and forth so the robot keeps its speed instead of resting against a wall.
    agents = FakeAgents(probe, 2, lambda obs: [1.0 if (obs.step // 4) % 2 else -1.0, 0.0])
    odom = probe.received["/robot1/odom"]
    world = processes.ros2_run("tdec_sim", "world", *world_args(
        "navigation_realtime.yaml", num_agents=2, rate=50.0, watchdog_timeout=0.2, episode_length=1000))

    def speed(msg: Odometry) -> float:
        return math.hypot(msg.twist.twist.linear.x, msg.twist.twist.linear.y)

    probe.spin_until(lambda: len(odom) > 10, 20, "realtime odometry")
    driving = len(odom)
    probe.spin_until(lambda: len(odom) > driving + 5 and speed(odom[-1]) > 0.2, 10, "robot 1 to move")
    agents.answering.clear()
    stopped = len(odom)
    probe.spin_until(lambda: len(odom) > stopped + 30, 10, "odometry after the actions stopped")
    assert max(speed(m) for m in odom[driving:stopped]) > 0.2
    assert speed(odom[-1]) < 0.01, "the watchdog should zero the force so damping stops the robot"
    assert world.poll() is None, "the world keeps running"


def test_step_and_reset_services_control_the_world(processes, probe):
    from tdec_msgs.srv import ResetSimulation, StepSimulation

    agents = FakeAgents(probe, 2, [0.0, 0.0])
    agents.answering.clear()  # nobody acts: only the services move the world
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", num_agents=2, episode_length=5,
                                                        first_action_timeout=600.0, action_timeout=600.0))
    step = probe.node.create_client(StepSimulation, "/world/step")
    reset = probe.node.create_client(ResetSimulation, "/world/reset")

    def call(client, request):
        probe.spin_until(client.service_is_ready, 30, f"service {client.srv_name}")
        future = client.call_async(request)
        probe.spin_until(future.done, 30, f"the answer of {client.srv_name}")
        return future.result().result

    assert call(step, StepSimulation.Request(steps=3)).result == 1
    probe.spin_until(lambda: len(agents.rewards(1)) == 3, 10, "three forced steps")
    assert [r.step for r in agents.rewards(1)] == [0, 1, 2]
    assert all(r.action_missing for r in agents.rewards(1)), "forced steps zero-fill and say so"
    assert call(step, StepSimulation.Request(steps=0)).result == 4, "zero steps is refused"
    assert call(reset, ResetSimulation.Request(scope=ResetSimulation.Request.SCOPE_SPAWNED)).result == 4, \
        "a scope the world does not implement is refused, not ignored"
    assert call(reset, ResetSimulation.Request(scope=ResetSimulation.Request.SCOPE_ALL, seed=7)).result == 1
    assert call(step, StepSimulation.Request(steps=1)).result == 1
    probe.spin_until(lambda: len(agents.rewards(1)) == 4, 10, "a step after the reset")
    assert (agents.rewards(1)[-1].episode, agents.rewards(1)[-1].step) == (0, 0), "SCOPE_ALL restarts at episode 0"


def next_hold(probe, agents: FakeAgents, mark: int, why: str) -> WorldStatus:
    """The first held status the world published after index ``mark`` of its status list that follows a
    stepping one (the hold after a release), once every reward of the steps it says it took has arrived."""
    def found() -> WorldStatus | None:
        stepping = False
        for status in agents.status[mark:]:
            stepping = stepping or status.state == "stepping"
            if stepping and status.state == "held":
                return status
        return None

    probe.spin_until(lambda: found() is not None, 30, why)
    held = found()
    last = (held.last_episode, held.last_step)
    probe.spin_until(lambda: bool(agents.rewards(1)) and (agents.rewards(1)[-1].episode, agents.rewards(1)[-1].step)
                     == last, 10, f"the rewards of every step up to {last}")
    return held


def held_steps(probe, agents: FakeAgents, why: str, mark: int = 0) -> int:
    """The steps a world that says it holds has taken; checked to stay put (a world that stepped on while
    saying it holds would be lying: nothing of its own is in flight once the last step's rewards are in)."""
    held = next_hold(probe, agents, mark, why)
    received = len(agents.rewards(1))
    probe.spin_for(1.0)
    assert agents.status[-1].state == "held" and len(agents.rewards(1)) == received, why
    return held.steps_done


def assert_released_for_exactly(probe, agents: FakeAgents, held: int, steps: int, release, why: str) -> None:
    """After ``release()`` the held world takes exactly ``steps`` more steps, then says it holds again."""
    mark = len(agents.status)
    release()
    assert held_steps(probe, agents, why, mark) == held + steps, why


def test_flow_control_holds_the_world_while_the_trainer_lags_and_resumes_when_it_catches_up(processes, probe):
    """A trainer counts from its first report (its join): the steps the world took between the trainer's
    connection and that report, which the trainer never received, must not hold the world for ever (a
    restarted trainer once reported 0 after 201 such steps, and the world held for good)."""
    from std_msgs.msg import UInt64

    agents = FakeAgents(probe, 2, [0.1, 0.1])
    progress = probe.node.create_publisher(UInt64, "/trainer/progress", TRAINING_QOS)
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", num_agents=2, max_trainer_lag=5,
                                                        episode_length=50))
    probe.spin_until(lambda: len(agents.rewards(1)) >= 6, 30, "the first steps")
    held = held_steps(probe, agents, "the world must stay held")
    # The trainer counts from the step at which the world first saw it (0 or 1 here): lag 5 allows 6 steps.
    assert held in (6, 7), "a trainer that has not reported yet holds the world 5 steps ahead (+1)"
    assert_released_for_exactly(probe, agents, held, 6, lambda: progress.publish(UInt64(data=0)),
                                "a first report of 0 (a join): the count runs from it, so 5 steps ahead again")
    held += 6
    assert_released_for_exactly(probe, agents, held, 4, lambda: progress.publish(UInt64(data=4)),
                                "4 transitions learned: exactly 4 more steps allowed")
    probe.node.destroy_publisher(progress)
    probe.spin_until(lambda: len(agents.rewards(1)) >= 30, 20, "the world to run on once no trainer is connected")


def test_trainer_progress_that_reaches_a_held_world_late_releases_exactly_its_steps_and_the_hold_is_followed(
        processes, probe):
    """What CI saw under load, provoked: the stopped trainer's last progress report, sent before the stop, reaches
    the world only after it said it holds. The world steps exactly the steps that report allows, says so, and holds
    again; ``settled_hold`` (what test_stalled_peers judges a stopped trainer's hold by) follows it there."""
    from std_msgs.msg import UInt64

    from tdec_sim.ros.plumbing import PROGRESS_QOS

    agents = FakeAgents(probe, 2, [0.1, 0.1])
    progress = probe.node.create_publisher(UInt64, "/trainer/progress", PROGRESS_QOS)
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", num_agents=2, max_trainer_lag=5,
                                                        episode_length=50))
    probe.spin_until(lambda: len(agents.rewards(1)) >= 1, 30, "the first steps")
    progress.publish(UInt64(data=0))  # the trainer joins: the count runs from here
    first = next_hold(probe, agents, 0, "the world to hold 5 steps ahead of the trainer")
    late: list[int] = []

    def deliver_late() -> None:  # the report in flight, delivered once the world has said it holds
        if not late and agents.status[-1].state == "held":
            late.append(first.trainer_transitions + 3)
            progress.publish(UInt64(data=late[0]))

    timer = probe.node.create_timer(0.05, deliver_late)
    mark = len(agents.status) - 1
    held = settled_hold(probe, agents.status, agents.rewards(1), mark, timeout=30.0)
    probe.node.destroy_timer(timer)
    assert late, "the late report was delivered"
    assert (held.trainer_transitions, held.steps_done) == (late[0], first.steps_done + 3), held
    assert held.state == "held" and held.held_by == "trainer_lag"


def test_a_grant_of_steps_holds_the_world_after_exactly_those_steps_until_the_next(processes, probe):
    """An on-policy trainer grants each world its share of the rollout (trainer/steps_granted): the world takes
    that many steps from when the grant arrives, then holds, so no step is taken while the policy changes."""
    from std_msgs.msg import UInt64

    from tdec_sim.ros.plumbing import GRANT_QOS, TRAINER_GRANT

    agents = FakeAgents(probe, 2, [0.1, 0.1])
    processes.ros2_run("tdec_sim", "world", *world_args("navigation.yaml", num_agents=2, episode_length=50))
    probe.spin_until(lambda: len(agents.rewards(1)) >= 3, 30, "the first steps, with no trainer")
    grants = probe.node.create_publisher(UInt64, f"/{TRAINER_GRANT}", GRANT_QOS)
    grants.publish(UInt64(data=5))
    probe.spin_until(lambda: len(agents.rewards(1)) >= 8, 10, "the steps granted")
    held = held_steps(probe, agents, "a world that has taken its grant holds")
    assert_released_for_exactly(probe, agents, held, 4, lambda: grants.publish(UInt64(data=4)),
                                "4 steps granted: exactly 4 more steps taken")
    probe.node.destroy_publisher(grants)
    probe.spin_until(lambda: len(agents.rewards(1)) >= held + 20, 20, "the world to run on once the trainer is gone")
