"""Every node's parameters: bad ones end the process in one line with exit code 2; runtime ones take `ros2 param set`.

`ros2 param set` is a SetParameters service call; this test makes the same calls from its own node.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters

from harness import Probe
from tdec_msgs.msg import Action, EpisodeStats, Observation
from tdec_policy.ros.launching import executable_path
from tdec_sim.ros.plumbing import STATS_QOS, TRAINING_QOS

RESULTS = Path(__file__).resolve().parent.parent / "results"


def command(package: str, executable: str, *args: str) -> list[str]:
    return [str(executable_path(package, executable)), *args]


def p(*assignments: str) -> list[str]:
    return ["--ros-args", *[arg for a in assignments for arg in ("-p", a)]]


BAD = [  # (command, what the one line must name)
    (command("tdec_sim", "world", *p("mode:=bogus")), "parameter mode:='bogus' is not allowed (allowed: one of"),
    (command("tdec_sim", "world", *p("num_agents:=0")), "parameter num_agents:=0 is not allowed (allowed: 1..64)"),
    (command("tdec_sim", "world", *p("num_agents:=abc")), "parameter num_agents:='abc' is not allowed (expects an"),
    (command("tdec_sim", "world", *p("action_timeout:=-1.0")), "parameter action_timeout:=-1.0 is not allowed"),
    (command("tdec_sim", "world", *p("scenario:=treasure_hunt", "num_agents:=3")), "exactly 2 agents, not 3"),
    (command("tdec_sim", "world", *p("drive:=mecanum")), "parameter drive:='mecanum' is not allowed (allowed: one of"),
    (command("tdec_sim", "world", *p("scenario:=treasure_hunt", "drive:=differential")), "does not take drive"),
    (command("tdec_sim", "world", *p("max_angular_speed:=0.0")), "parameter max_angular_speed:=0.0 is not allowed"),
    (command("tdec_policy", "agent"), "--id N is required"),
    (command("tdec_policy", "agent", "--id", "0"), "--id must be 1 or more"),
    (command("tdec_policy", "agent", "--id", "1", *p("robot_id:=2")), "parameter robot_id:=2 is not allowed"),
    (command("tdec_policy", "agent", "--id", "1", *p("num_agents:=0")), "parameter num_agents:=0 is not allowed"),
    (command("tdec_policy", "trainer", *p("algo:=maq")), "parameter algo:='maq' is not allowed (allowed: one of"),
    (command("tdec_policy", "trainer", *p("num_agents:=abc")), "parameter num_agents:='abc' is not allowed"),
    (command("tdec_policy", "trainer", *p("epsilon_init:=0.5")), "madpg_tdec does not read epsilon_init"),
    (command("tdec_policy", "trainer", *p("fleets:=[fleet1, fleet1]")), "fleets:=['fleet1', 'fleet1'] is not allowed"),
    (command("tdec_policy", "trainer", *p("fleets:=['', fleet2]")), "mixes the trainer's own namespace"),
    (command("tdec_policy", "record", *p("topics:=5")), "parameter topics:=5 is not allowed (expects a list"),
    # a checkpoint of the wrong kind: a value-based model has no actor (simulation C's policies deploy: issue 25)
    (command("tdec_policy", "deploy", "--id", "1", *p(f"checkpoint:={RESULTS}/paper/B/vdn_tdec/seed_8/best.pt")),
     "algorithm 'vdn_tdec' has no actor networks"),
    (command("tdec_policy", "deploy", "--id", "1"), "deploy: parameter checkpoint is required"),
]


def test_every_bad_parameter_exits_2_with_one_line_and_no_traceback(ros_domain: int, tmp_path: Path):
    existing = tmp_path / "bag"
    existing.mkdir()
    cases = [*BAD, (command("tdec_policy", "record", *p(f"output:={existing}")), "parameter output:=")]
    started = [(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), argv, expected)
               for argv, expected in cases]  # all at once: each only imports and declares
    for proc, argv, expected in started:
        out, err = proc.communicate(timeout=120)
        shown = " ".join(Path(argv[0]).name if i == 0 else a for i, a in enumerate(argv))
        assert proc.returncode == 2, f"{shown}: exit {proc.returncode}\n{out}{err}"
        assert "Traceback" not in out + err, f"{shown}: traceback\n{err}"
        # Fast DDS's own shared-memory port log is not the node's: these nodes create their participants at once,
        # and on a loaded machine Fast DDS's 2 s wait for the SHM port lock times out, logs, and takes another
        # port (eProsima/Fast-DDS#6117); the node still refuses its parameter as asserted.
        lines = [line for line in (out + err).splitlines() if line.strip() and "RTPS_TRANSPORT_SHM" not in line]
        assert len(lines) == 1 and expected in lines[0], f"{shown}: {lines}"


HELP = [("tdec_sim", "world", "scenario"), ("tdec_policy", "agent", "checkpoint"), ("tdec_policy", "trainer", "algo"),
        ("tdec_policy", "record", "output"), ("tdec_policy", "deploy", "drive"), ("tdec_policy", "view", "port")]


def test_every_node_answers_help_with_its_parameters_and_starts_nothing(tmp_path: Path):
    """`trainer --help` trained and `record --help` wrote a bag (rclpy ignores --help): each prints and exits 0."""
    started = [(subprocess.Popen(command(package, executable, "--help"), cwd=tmp_path, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True), executable, parameter)
               for package, executable, parameter in HELP]
    for proc, executable, parameter in started:
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, f"{executable} --help: exit {proc.returncode}\n{out}{err}"
        assert "parameters (--ros-args -p NAME:=VALUE" in out and f"  {parameter} (default " in out, out
    assert list(tmp_path.iterdir()) == [], "a node asked for its help left files behind (a bag?)"


class ParameterClient:
    """What `ros2 param get/set/describe` do, as service calls from the probe's node."""

    def __init__(self, probe: Probe, node: str) -> None:
        self.probe = probe
        self.set = probe.node.create_client(SetParameters, f"{node}/set_parameters")
        self.get = probe.node.create_client(GetParameters, f"{node}/get_parameters")
        self.describe = probe.node.create_client(DescribeParameters, f"{node}/describe_parameters")

    def set_one(self, name: str, value: object):
        if isinstance(value, bool):
            v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        elif isinstance(value, int):
            v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
        else:
            v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=v)])
        return self.probe.call(self.set, request).results[0]

    def get_one(self, name: str):
        value = self.probe.call(self.get, GetParameters.Request(names=[name])).values[0]
        return {ParameterType.PARAMETER_DOUBLE: value.double_value, ParameterType.PARAMETER_INTEGER:
                value.integer_value, ParameterType.PARAMETER_BOOL: value.bool_value}.get(value.type)

    def descriptor(self, name: str):
        return self.probe.call(self.describe, DescribeParameters.Request(names=[name])).descriptors[0]


@pytest.fixture
def probe(ros_domain: int):
    pr = Probe()
    yield pr
    pr.close()


def test_runtime_parameters_are_validated_applied_and_the_rest_are_read_only(processes, probe):
    episodes = probe.collect(EpisodeStats, "/world/episode_stats", STATS_QOS)
    for r in (1, 2, 3):  # with the action publishers below, the world starts lockstep
        probe.collect(Observation, f"/robot{r}/observation")
    actions = [probe.node.create_publisher(Action, f"/robot{r}/action", TRAINING_QOS) for r in (1, 2, 3)]
    world = processes.ros2_run("tdec_sim", "world")
    agent = processes.ros2_run("tdec_policy", "agent", "--id", "1")
    processes.ros2_run("tdec_policy", "trainer")
    world_params, agent_params = ParameterClient(probe, "/world"), ParameterClient(probe, "/robot1/agent")
    trainer_params = ParameterClient(probe, "/trainer")

    refused = world_params.set_one("num_agents", 5)
    assert not refused.successful and "read-only" in refused.reason
    assert "read-only: the scenario" in world_params.descriptor("num_agents").description
    bad = world_params.set_one("action_timeout", -1.0)
    assert not bad.successful and "action_timeout:=-1.0 refused" in bad.reason
    assert world_params.get_one("action_timeout") == 1.0, "a refused value leaves the parameter as it was"
    assert world_params.set_one("rate", 20).successful, "an integer for a float parameter means that float"
    assert world_params.get_one("rate") == 20.0
    assert "settable at runtime" in world_params.descriptor("rate").description

    # Applied, not just stored: without agents the world steps on timeouts we shorten, and stops after one episode.
    for name, value in (("first_action_timeout", 0.05), ("action_timeout", 0.01), ("max_episodes", 1)):
        assert world_params.set_one(name, value).successful, name
    probe.spin_until(lambda: world.poll() is not None, 60, "the world to finish the one episode it was set to")
    assert world.returncode == 0 and len(episodes) == 1 and episodes[0].steps == 50
    assert episodes[0].missing_actions >= 2 * 50, "robots 2 and 3 have no agent: zero-filled on the shortened timeout"

    assert agent_params.set_one("explore", False).successful
    assert agent_params.get_one("explore") is False
    assert not agent_params.set_one("num_agents", 2).successful
    assert trainer_params.set_one("weights_period", 0.5).successful
    assert trainer_params.get_one("weights_period") == 0.5
    assert not trainer_params.set_one("stats_period", -1.0).successful
    assert not trainer_params.set_one("batch_size", 32).successful, "hyper-parameters are read-only"
    # The trainer's defaults: the paper's Table III, but for the two online ones (config.ONLINE_OVERRIDES)
    assert (trainer_params.get_one("tau"), trainer_params.get_one("learning_starts")) == (0.01, 250)
    assert (trainer_params.get_one("gamma"), trainer_params.get_one("lr_actor")) == (0.95, 0.01)
    assert agent_params.set_one("status_period", 0.2).successful
    probe.spin_until(lambda: processes.log_of(agent).count("peers last acted") >= 2, 30,
                     "the agent's status lines at the new period")
    del actions


def test_an_agent_for_a_robot_the_world_does_not_have_says_so_and_so_does_the_world(processes, probe):
    world = processes.ros2_run("tdec_sim", "world")
    agent = processes.ros2_run("tdec_policy", "agent", "--id", "7")
    probe.spin_until(lambda: "no world serves robot 7: the world on this graph serves robots 1..3"
                     in processes.log_of(agent), 30, "the agent to say the world does not serve robot 7")
    probe.spin_until(lambda: "/robot7/action has a publisher, but this world serves robots 1..3"
                     in processes.log_of(world), 30, "the world to warn about robot 7's action publisher")
    assert world.poll() is None and agent.poll() is None


def test_a_second_world_on_the_same_graph_is_named_and_the_trainer_says_why_it_refuses_repeats(processes, probe):
    """A by-hand run once showed the trainer's misaligned count only: a second world on the domain repeated
    every (episode, step). Each world now names the other, and the trainer names what it refused and why."""
    worlds = [processes.ros2_run("tdec_sim", "world"),
              processes.ros2_run("tdec_sim", "world", "--ros-args", "-r", "__node:=world2")]
    trainer = processes.ros2_run("tdec_policy", "trainer")
    for world in worlds:
        probe.spin_until(lambda w=world: "a second world on this graph (same ROS_DOMAIN_ID and namespace)?"
                         in processes.log_of(w), 60, "each world to name the other")
    observation = probe.node.create_publisher(Observation, "/robot1/observation", TRAINING_QOS)
    repeat = Observation(robot_id=1, episode=0, step=0, data=[0.0] * 14)  # navigation's 14 numbers

    def refused() -> bool:
        observation.publish(repeat)
        return "the fleet: ignored the obs of robot 1 for episode 0, step 0: a repeat" in processes.log_of(trainer)
    probe.spin_until(refused, 60, "the trainer to say why it refused the repeated observation")
    assert all(n.poll() is None for n in (*worlds, trainer)), "refusing foreign data stops no node"


def test_a_parameter_a_node_does_not_declare_is_warned_about_with_the_closest_declared_name(processes, probe):
    world = processes.ros2_run("tdec_sim", "world", *p("rat:=20", "wheelbase:=0.16", "max_episodes:=1"))
    agent = processes.ros2_run("tdec_policy", "agent", "--id", "1", *p("explor:=false"))
    probe.spin_until(lambda: "rat is not a parameter" in processes.log_of(world)
                     and "explor is not a parameter" in processes.log_of(agent), 60, "the nodes' warnings")
    world_log, agent_log = processes.log_of(world), processes.log_of(agent)
    assert "parameter rat is not a parameter of /world and is ignored; did you mean rate?" in world_log
    assert "parameter wheelbase is not a parameter of /world and is ignored; it declares" in world_log
    assert "parameter explor is not a parameter of /robot1/agent and is ignored; did you mean explore?" in agent_log
    assert "max_episodes is not a parameter" not in world_log, "a declared parameter is not warned about"
