"""The agent node in its own process: one action per observation, validated weights, checkpoint deployment."""

from __future__ import annotations

import array
import dataclasses
import math

import numpy as np
import pytest
import torch
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from harness import Probe
from tdec_msgs.msg import Action, ActorWeights, Observation
from tdec_policy.core.algos import make_algo
from tdec_policy.core.checkpoint import save_atomic
from tdec_policy.core.config import online_defaults
from tdec_policy.core.nets import Actor, EgocentricOrder
from tdec_policy.core.spec import spec_from_env
from tdec_policy.ros.weights_msg import WeightsRejected, action_std_of, pack_actor, unpack_actor
from tdec_sim.core.scenarios import make_env
from tdec_sim.ros.plumbing import TRAINING_QOS, WEIGHTS_QOS

OBS_DIM = 10


def actor(seed: int, order: EgocentricOrder | None = None) -> Actor:
    torch.manual_seed(seed)
    return Actor(OBS_DIM, 2, (16, 16), input_order=order).eval()


ORDER = EgocentricOrder((0, 2, -1, 4, 2))  # two targets at 0..3, two peers at 4..7 of the 10 values


def gaussian_log_prob(action: np.ndarray, mean: np.ndarray, std: np.ndarray) -> float:
    z = (np.asarray(action, np.float64) - mean) / std
    return float(np.sum(-0.5 * z**2 - np.log(std) - 0.5 * math.log(2 * math.pi)))


def test_a_mappo_actor_crosses_the_weights_message_with_its_input_order_and_std() -> None:
    """The trainer's mappo_tdec actors arrive as they act in training: sorted inputs, the policy's std."""
    spec = spec_from_env(make_env("navigation"), seed=1)
    learner = make_algo("mappo_tdec", spec, online_defaults("navigation")[1], 1)
    msg = pack_actor(learner.export_actors()[1], 2, 3, "mappo_tdec", 0.0, learner.std)
    assert list(msg.input_order) == list(learner.order.spec)
    np.testing.assert_array_equal(action_std_of(msg), learner.std.astype(np.float32))
    received = unpack_actor(msg, 2, None, None)
    obs = np.random.default_rng(0).normal(size=(3, spec.obs_dim)).astype(np.float32)
    np.testing.assert_allclose(received.act(obs[1]), learner.act(obs, explore=False)[1], rtol=1e-5, atol=1e-6)

    def refused(edit, expected: Actor | None = None) -> str:
        bad = pack_actor(learner.export_actors()[1], 2, 4, "mappo_tdec", 0.0, learner.std)
        edit(bad)
        with pytest.raises(WeightsRejected) as why:
            unpack_actor(bad, 2, None, expected)
        return str(why.value)

    assert "action_std" in refused(lambda m: setattr(m, "action_std", array.array("f", [0.5, -0.1])))
    assert "action_std" in refused(lambda m: setattr(m, "action_std", array.array("f", [0.5])))
    assert "does not fit" in refused(lambda m: setattr(m, "input_order", [spec.obs_dim - 2, 3, -1, 0, 2]))
    assert "input_order" in refused(lambda m: setattr(m, "input_order", [0, 1]))
    unsorted = Actor(spec.obs_dim, spec.act_dim, received.hidden_sizes)
    assert "input order" in refused(lambda m: None, expected=unsorted), "the order may not change under an agent"



def test_a_residual_mappo_actor_crosses_the_weights_message_with_its_hold_term() -> None:
    """A ``ppo_hold_radius`` policy acts as in training after the message; a hold that does not fit the
    observation, or that changes under an agent, is refused."""
    spec = spec_from_env(make_env("dynamic_targets"), seed=1)
    cfg = dataclasses.replace(online_defaults("dynamic_targets")[1], ppo_hold_radius=1.0)
    learner = make_algo("mappo_tdec", spec, cfg, 1)
    msg = pack_actor(learner.export_actors()[0], 1, 3, "mappo_tdec", 0.0, learner.std)
    received = unpack_actor(msg, 1, None, None)
    assert received.hold is not None
    obs = np.random.default_rng(0).normal(scale=0.5, size=(4, spec.obs_dim)).astype(np.float32)
    assert np.abs(learner.hold(obs)[0]).sum() > 0, "robot 1 holds in this observation"
    np.testing.assert_allclose(received.act(obs[0]), learner.act(obs, explore=False)[0], rtol=1e-5, atol=1e-6)

    def refused(hold: list[float], expected: Actor | None = None) -> str:
        bad = pack_actor(learner.export_actors()[0], 1, 4, "mappo_tdec", 0.0, learner.std)
        next(t for t in bad.tensors if t.name == "hold_term").data = array.array("f", hold)
        with pytest.raises(WeightsRejected) as why:
            unpack_actor(bad, 1, None, expected)
        return str(why.value)

    good = learner.hold.as_tensor().tolist()
    assert "does not fit" in refused([spec.obs_dim - 2, *good[1:]])
    assert "7 or 9 finite numbers" in refused([*good[:4], float("nan"), *good[5:]])
    assert "7 or 9 finite numbers" in refused(good[:5])
    assert "positive radius" in refused([*good[:4], -0.1, *good[5:]])
    assert "hold term" in refused([*good[:4], 0.5, *good[5:]], expected=received), "the hold may not change"


def test_an_assigned_hold_crosses_the_weights_message_and_a_peers_block_outside_the_observation_is_refused() -> None:
    spec = spec_from_env(make_env("dynamic_targets"), seed=1)
    cfg = dataclasses.replace(online_defaults("dynamic_targets")[1], ppo_hold_radius=100.0, ppo_hold_target="assigned")
    learner = make_algo("mappo_tdec", spec, cfg, 1)
    msg = pack_actor(learner.export_actors()[1], 2, 3, "mappo_tdec", 0.0, learner.std)
    received = unpack_actor(msg, 2, None, None)
    assert received.hold is not None and received.hold.assigned and received.hold.spec == learner.hold.spec
    obs = np.random.default_rng(1).normal(scale=0.5, size=(4, spec.obs_dim)).astype(np.float32)
    np.testing.assert_allclose(received.act(obs[1]), learner.act(obs, explore=False)[1], rtol=1e-5, atol=1e-6)
    bad = pack_actor(learner.export_actors()[1], 2, 4, "mappo_tdec", 0.0, learner.std)
    tensor = next(t for t in bad.tensors if t.name == "hold_term")
    tensor.data = array.array("f", [*learner.hold.spec[:7], spec.obs_dim - 2, 3])
    with pytest.raises(WeightsRejected, match="does not fit an observation"):
        unpack_actor(bad, 2, None, None)

class AgentHarness:
    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.obs_pub = probe.node.create_publisher(Observation, "/robot1/observation", TRAINING_QOS)
        self.weights_pub = probe.node.create_publisher(ActorWeights, "/robot1/actor_weights", WEIGHTS_QOS)
        self.actions = probe.collect(Action, "/robot1/action", TRAINING_QOS)
        self.step = 0

    def observe(self, data: np.ndarray, expect_answer: bool = True) -> Action | None:
        msg = Observation(robot_id=1, episode=0, step=self.step)
        msg.data = array.array("f", np.asarray(data, np.float32).tobytes())
        before = len(self.actions)
        self.obs_pub.publish(msg)
        self.step += 1
        if not expect_answer:
            self.probe.spin_for(0.5)
            assert len(self.actions) == before
            return None
        self.probe.spin_until(lambda: len(self.actions) > before, 30, f"the action for step {msg.step}")
        return self.actions[-1]


@pytest.fixture
def probe(ros_domain: int):
    p = Probe()
    yield p
    p.close()


def test_agent_acts_once_per_step_and_refuses_bad_weights_keeping_its_policy(processes, probe):
    h = AgentHarness(probe)
    processes.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", "num_agents:=1")
    probe.spin_until(lambda: h.obs_pub.get_subscription_count() > 0, 30, "the agent to subscribe")
    good = actor(1)
    h.weights_pub.publish(pack_actor(good.state_dict(), 1, 5, "madpg_tdec", 0.0))
    x = np.linspace(-1, 1, OBS_DIM)
    answer = h.observe(x)
    assert answer.policy_version == 5 and (answer.episode, answer.step) == (0, 0)
    np.testing.assert_allclose(answer.data, good.act(x), rtol=1e-5, atol=1e-6)

    # The same (episode, step) again: no second action.
    h.step = 0
    h.observe(x, expect_answer=False)
    h.step = 1

    nan = pack_actor(actor(2).state_dict(), 1, 6, "madpg_tdec", 0.0)
    nan.tensors[0].data[0] = math.nan
    wrong_shape = pack_actor(Actor(OBS_DIM + 1, 2, (16, 16)).state_dict(), 1, 7, "madpg_tdec", 0.0)
    old_version = pack_actor(actor(3).state_dict(), 1, 4, "madpg_tdec", 0.0)
    other_robot = pack_actor(actor(3).state_dict(), 2, 9, "madpg_tdec", 0.0)
    for bad in (nan, wrong_shape, old_version, other_robot):
        h.weights_pub.publish(bad)
        answer = h.observe(x)
        assert answer.policy_version == 5, f"weights version {bad.version} must be refused"
        np.testing.assert_allclose(answer.data, good.act(x), rtol=1e-5, atol=1e-6)

    newer = actor(4)
    h.weights_pub.publish(pack_actor(newer.state_dict(), 1, 8, "madpg_tdec", 0.0))
    probe.spin_until(lambda: h.observe(x).policy_version == 8, 30, "the valid newer weights to be used")
    np.testing.assert_allclose(h.actions[-1].data, newer.act(x), rtol=1e-5, atol=1e-6)


def test_agent_deploys_from_a_checkpoint_without_a_trainer(processes, probe, tmp_path):
    trained = [actor(11), actor(12)]
    save_atomic(tmp_path / "checkpoint.pt", {"meta": {"algo": "madpg_tdec"},
                                             "actors": [a.state_dict() for a in trained]})
    h = AgentHarness(probe)
    processes.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", "num_agents:=2",
                       "-p", f"checkpoint:={tmp_path}")
    probe.spin_until(lambda: h.obs_pub.get_subscription_count() > 0, 30, "the agent to subscribe")
    x = np.full(OBS_DIM, 0.3)
    answer = h.observe(x)
    assert answer.policy_version == 0
    np.testing.assert_allclose(answer.data, trained[0].act(x), rtol=1e-5, atol=1e-6)
    assert math.isnan(answer.log_prob), "a checkpoint's greedy action is no sample: no log-probability"


def test_an_exploring_agent_with_on_policy_weights_sends_its_unclipped_sample_and_its_log_probability(
        processes, probe):
    h = AgentHarness(probe)
    processes.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", "num_agents:=1")
    probe.spin_until(lambda: h.obs_pub.get_subscription_count() > 0, 30, "the agent to subscribe")
    policy, std = actor(5, ORDER), np.array([2.0, 0.5], np.float32)
    h.weights_pub.publish(pack_actor(policy.state_dict(), 1, 7, "mappo_tdec", 0.0, std))
    rng = np.random.default_rng(1)
    answers = []
    for _ in range(12):
        x = rng.normal(size=OBS_DIM).astype(np.float32)
        answer = h.observe(x)
        answers.append(answer)
        assert answer.policy_version == 7
        mean = policy.act(x)  # the sorted actor's mean: the order crossed the message
        assert answer.log_prob == pytest.approx(gaussian_log_prob(answer.data, mean, std), abs=1e-4)
    outside = sum(abs(a.data[0]) > 1.0 for a in answers)
    assert outside > 0, "a std of 2 puts samples outside [-1, 1]: the agent must send them unclipped"


def _observation(step: int, data: np.ndarray) -> Observation:
    msg = Observation(robot_id=1, episode=0, step=step)
    msg.data = array.array("f", np.asarray(data, np.float32).tobytes())
    return msg


def _checkpoint_agent(processes, probe: Probe, tmp_path) -> tuple:
    """An agent acting from a checkpoint, and this probe's observation publisher once the agent reads it."""
    save_atomic(tmp_path / "checkpoint.pt", {"meta": {"algo": "madpg_tdec"}, "actors": [actor(21).state_dict()]})
    obs_pub = probe.node.create_publisher(Observation, "/robot1/observation", TRAINING_QOS)
    agent = processes.ros2_run("tdec_policy", "agent", "--id", "1", "--ros-args", "-p", "num_agents:=1",
                               "-p", f"checkpoint:={tmp_path}")
    probe.spin_until(lambda: obs_pub.get_subscription_count() > 0, 30, "the agent to subscribe")
    return agent, obs_pub


def test_the_first_action_waits_until_the_world_that_observed_reads_actions(processes, probe, tmp_path):
    """A reliable volatile writer gives a reader it matches late nothing: the first action waits until the
    observation's publisher (the world) is matched as a reader of the actions, as it is at once on a graph
    whose world reads actions before it observes (an agent answering at once would lose step 0 here)."""
    agent, obs_pub = _checkpoint_agent(processes, probe, tmp_path)
    obs_pub.publish(_observation(0, np.full(OBS_DIM, 0.2)))
    probe.spin_until(lambda: "holding step 0: the action writer has matched 0 of the 0 readers" in
                     processes.log_of(agent), 30, "the agent to hold step 0 for the world that reads no actions yet")
    actions = probe.collect(Action, "/robot1/action", TRAINING_QOS)
    probe.spin_until(lambda: len(actions) == 1, 30, "step 0's action to reach the world that began reading late")
    assert (actions[0].episode, actions[0].step) == (0, 0)


def test_a_reader_the_action_writer_cannot_serve_delays_the_first_action_only_for_a_while(processes, probe, tmp_path):
    """A transient-local reader never matches the agent's volatile writer: the agent acts anyway, and says why."""
    unserved = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    probe.node.create_subscription(Action, "/robot1/action", lambda msg: None, unserved)
    actions = probe.collect(Action, "/robot1/action", TRAINING_QOS)
    agent, obs_pub = _checkpoint_agent(processes, probe, tmp_path)
    obs_pub.publish(_observation(0, np.full(OBS_DIM, 0.2)))
    probe.spin_until(lambda: len(actions) == 1, 30, "step 0's action despite the reader it cannot serve")
    assert "with 1 of the 2 readers the graph lists on /robot1/action matched" in processes.log_of(agent)
