"""World and trainer as managed nodes, driven through the lifecycle services as a lifecycle manager would."""

from __future__ import annotations

from pathlib import Path

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from test_world_node import world_args

from harness import Probe
from tdec_msgs.msg import Observation, RewardVector, TrainingStats, WorldStatus
from tdec_msgs.srv import StepSimulation
from tdec_sim.ros.plumbing import STATE_QOS, STATS_QOS, STATUS_QOS, TRAINING_QOS


class Lifecycle:
    """`ros2 lifecycle get/set` for one node."""

    def __init__(self, probe: Probe, node: str) -> None:
        self.probe = probe
        self.change = probe.node.create_client(ChangeState, f"/{node}/change_state")
        self.get = probe.node.create_client(GetState, f"/{node}/get_state")

    def state(self) -> str:
        return self.probe.call(self.get, GetState.Request(), resend_after=5.0).current_state.label

    def set(self, transition: int) -> bool:
        return self.probe.call(self.change, ChangeState.Request(transition=Transition(id=transition))).success


def test_the_world_configures_activates_pauses_resumes_cleans_up_and_shuts_down(processes, ros_domain):
    probe = Probe()
    try:
        odom = probe.collect(Odometry, "/robot1/odom", STATE_QOS)
        obs = probe.collect(Observation, "/robot1/observation", TRAINING_QOS)
        status = probe.collect(WorldStatus, "/world/status", STATUS_QOS)
        world = processes.ros2_run("tdec_sim", "world", *world_args(
            "navigation_realtime.yaml", num_agents=1, rate=50.0, episode_length=100_000, autostart=False))
        life = Lifecycle(probe, "world")
        assert life.state() == "unconfigured"
        assert probe.node.count_publishers("/robot1/odom") == 0, "nothing exists before configure"

        assert life.set(Transition.TRANSITION_CONFIGURE) and life.state() == "inactive"
        probe.spin_until(lambda: probe.publishers_matched("/robot1/odom") == 1, 30, "the configured world's odometry")
        probe.spin_for(0.5)
        assert obs == [] and odom == [], "an inactive world does not step"
        step = probe.node.create_client(StepSimulation, "/world/step")
        probe.spin_until(step.service_is_ready, 10, "the step service")
        future = step.call_async(StepSimulation.Request(steps=1))
        probe.spin_until(future.done, 10, "the step answer")
        assert future.result().result.result == 3, "RESULT_INCORRECT_STATE while inactive"

        assert life.set(Transition.TRANSITION_ACTIVATE) and life.state() == "active"
        probe.spin_until(lambda: len(obs) > 20, 30, "the active world to step")
        assert life.set(Transition.TRANSITION_DEACTIVATE) and life.state() == "inactive"
        # The world says where it paused; once that step's observation (the one after its last step) is in,
        # nothing of its own is in flight, so anything that still came would be a step taken while inactive.
        probe.spin_until(lambda: status and status[-1].state == "inactive", 30, "the world to say it is inactive")
        paused = status[-1]
        after_last = {(paused.last_episode, paused.last_step + 1), (paused.last_episode + 1, 0)}
        probe.spin_until(lambda: (obs[-1].episode, obs[-1].step) in after_last, 30,
                         f"the observation after the last step {paused.last_episode, paused.last_step}")
        paused_at = len(obs)
        probe.spin_for(0.5)
        assert len(obs) == paused_at, "deactivated: no step"
        last = obs[-1]
        assert life.set(Transition.TRANSITION_ACTIVATE)
        probe.spin_until(lambda: len(obs) > paused_at + 5, 30, "the world to resume")
        resumed = obs[paused_at]
        assert (resumed.episode, resumed.step) == (last.episode, last.step), "it resumes the step it paused in"
        assert obs[-1].step > last.step

        assert life.set(Transition.TRANSITION_DEACTIVATE) and life.set(Transition.TRANSITION_CLEANUP)
        assert life.state() == "unconfigured"
        probe.spin_until(lambda: probe.node.count_publishers("/robot1/odom") == 0, 30, "cleanup to remove the topics")
        assert life.set(Transition.TRANSITION_CONFIGURE) and life.state() == "inactive", "configurable again"
        assert life.set(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert world.wait(15) == 0, "a finalized world ends its process"
    finally:
        probe.close()


def test_the_trainer_subscribes_only_while_active_and_checkpoints_when_shut_down(processes, ros_domain, tmp_path: Path):
    probe = Probe()
    try:
        stats = probe.collect(TrainingStats, "/trainer/stats", STATS_QOS)
        probe.node.create_publisher(RewardVector, "/robot1/reward", TRAINING_QOS)
        trainer = processes.ros2_run("tdec_policy", "trainer", "--ros-args", "-p", "autostart:=false",
                                     "-p", "num_agents:=2", "-p", "stats_period:=0.2",
                                     "-p", f"checkpoint_dir:={tmp_path / 'ckpt'}")
        life = Lifecycle(probe, "trainer")
        assert life.state() == "unconfigured"
        assert life.set(Transition.TRANSITION_CONFIGURE) and life.state() == "inactive"
        probe.spin_until(lambda: probe.publishers_matched("/trainer/stats") == 1, 30, "the configured trainer's stats")
        assert probe.node.count_subscribers("/robot1/reward") == 0, "an inactive trainer takes no experience"

        assert life.set(Transition.TRANSITION_ACTIVATE) and life.state() == "active"
        probe.spin_until(lambda: probe.node.count_subscribers("/robot1/reward") == 1, 30,
                         "the active trainer to subscribe")
        probe.spin_until(lambda: len(stats) >= 3, 30, "periodic statistics while active")
        assert life.set(Transition.TRANSITION_DEACTIVATE) and life.state() == "inactive"
        probe.spin_until(lambda: probe.node.count_subscribers("/robot1/reward") == 0, 30, "deactivate to unsubscribe")

        assert not (tmp_path / "ckpt" / "checkpoint.pt").exists()
        assert life.set(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert trainer.wait(30) == 0
        assert (tmp_path / "ckpt" / "checkpoint.pt").is_file(), "shutdown writes the checkpoint"
    finally:
        probe.close()


def test_ros2_run_starts_the_world_active_by_default(processes, ros_domain):
    probe = Probe()
    try:
        processes.ros2_run("tdec_sim", "world", *world_args("navigation_realtime.yaml", num_agents=1))
        assert Lifecycle(probe, "world").state() == "active", "autostart (default true): configured and activated"
    finally:
        probe.close()
