"""A fleet on "another machine": its world and agents in a network namespace this test makes, one trainer outside.

The namespace reaches the host only through a veth pair on a private /30 made for the test (nothing
is routed or forwarded beyond it). Discovery is what the ROS guide gives for machines that do not
discover each other by multicast: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no multicast at all)
with ROS_STATIC_PEERS naming the other side's address. A network namespace alone still shares
/dev/shm with the host, and through it Fast DDS's shared-memory transport can join two processes
without the network (a loaded run once saw 166 bytes cross the veth). So the remote processes also
get a /dev/shm of their own (a tmpfs in a mount namespace of theirs, checked in /proc/<pid>/mountinfo):
the remote fleet's data can reach the trainer only over the veth, and every remote transition the
trainer says it learned crossed it.
The trainer learns from a local fleet and from the remote one at once.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_fleets import ROBOTS, SHARED, SharedTrainerGraph

LOCAL, REMOTE = "fleet1", "fleet2"
# The namespace tests change their process's DDS state for good (its participants keep the peers, the discovery
# server and the interfaces they were made with), so they run in a pytest process of their own.
IN_OWN_PROCESS = os.environ.get("TDEC_NETNS_OWN_PROCESS") == "1"


@pytest.mark.skipif(IN_OWN_PROCESS, reason="this is the namespace tests' own process")
def test_the_namespace_tests_pass_in_a_pytest_process_of_their_own() -> None:
    """Run this module's namespace tests in a child pytest, so that the tests after them keep a clean DDS."""
    child = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", __file__],
                           cwd=Path(__file__).resolve().parents[1], env={**os.environ, "TDEC_NETNS_OWN_PROCESS": "1"},
                           capture_output=True, text=True, timeout=1800, check=False)
    summary = child.stdout.strip().splitlines()[-1] if child.stdout.strip() else child.stderr
    assert child.returncode == 0, child.stdout[-6000:] + child.stderr[-2000:]
    if "passed" not in summary:  # every namespace test skipped: say why, as they did
        pytest.skip(f"the namespace tests skipped in their own process: {child.stdout[-600:]}")
    assert "2 passed" in summary, summary


@dataclass
class NetnsLink:
    """A network namespace with one veth end at ``remote_ip``; the host's end is ``host_if`` at ``host_ip``."""

    name: str
    host_if: str
    host_ip: str
    remote_ip: str


def shm_source(pid: int) -> str | None:
    """The source of the filesystem process ``pid`` sees at /dev/shm (in its mount namespace), None if none."""
    source = None
    for line in Path(f"/proc/{pid}/mountinfo").read_text().splitlines():
        fields, _, filesystem = line.partition(" - ")
        if fields.split()[4] == "/dev/shm":
            source = filesystem.split()[1]  # the last mount on /dev/shm is the one seen
    return source


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


def _unused_subnet() -> int:
    """A 10.251.<n>.0/30 that no route of the host already covers."""
    routes = _ip("-4", "route", "show", "table", "all").stdout + _ip("-4", "addr").stdout
    for offset in range(250):
        n = (os.getpid() + offset) % 250
        if f"10.251.{n}." not in routes:
            return n
    pytest.fail("every 10.251.<n>.0/30 test subnet is taken")


@pytest.fixture
def netns_link() -> Iterator[NetnsLink]:
    """Make the namespace and the veth pair; delete both afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed: no network namespaces on this machine")
    tag = f"{os.getpid() % 100000}"
    name, host_if, ns_if = f"tdec-fleet-{tag}", f"tdh{tag}", f"tdn{tag}"
    made = _ip("netns", "add", name)
    if made.returncode != 0:
        pytest.skip(f"`ip netns add` is unavailable here: {made.stderr.strip()}")
    n = _unused_subnet()
    link = NetnsLink(name, host_if, f"10.251.{n}.1", f"10.251.{n}.2")
    try:
        for args in (("link", "add", host_if, "type", "veth", "peer", "name", ns_if),
                     ("link", "set", ns_if, "netns", name),
                     ("addr", "add", f"{link.host_ip}/30", "dev", host_if),
                     ("link", "set", host_if, "up"),
                     ("-n", name, "addr", "add", f"{link.remote_ip}/30", "dev", ns_if),
                     ("-n", name, "link", "set", ns_if, "up"),
                     ("-n", name, "link", "set", "lo", "up")):
            done = _ip(*args)
            assert done.returncode == 0, f"ip {' '.join(args)}: {done.stderr}"
        yield link
    finally:
        _ip("link", "del", host_if)  # deletes both ends
        _ip("netns", "del", name)


@pytest.mark.skipif(not IN_OWN_PROCESS, reason="runs in its own pytest process: test_the_namespace_tests_pass_in_...")
@pytest.mark.parametrize("discovery", ["static_peers", "discovery_server"])
def test_a_fleet_in_another_network_namespace_joins_the_trainer(
        discovery: str, netns_link: NetnsLink, processes, ros_domain, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch):
    """``static_peers``: each side names the other's address. ``discovery_server``: a Fast DDS discovery server
    on the host's veth address (`fastdds discovery -i 0 -l <address> -p <port>`), every participant its client."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # no multicast on any interface
    if discovery == "static_peers":  # the host side (this probe, the trainer, the local fleet) reaches the namespace
        monkeypatch.setenv("ROS_STATIC_PEERS", netns_link.remote_ip)
        remote_env = {**os.environ, "ROS_STATIC_PEERS": netns_link.host_ip}
    else:
        # `fastdds discovery ARGS` runs fast-discovery-server ARGS in a child; started directly, it stops with the test.
        tool = shutil.which("fast-discovery-server")
        assert tool is not None, "fast-discovery-server (Fast DDS's tools, beside `fastdds`) is not on PATH"
        port = str(20000 + ros_domain)
        processes.start([tool, "-i", "0", "-l", netns_link.host_ip, "-p", port], "discovery-server")
        monkeypatch.setenv("ROS_DISCOVERY_SERVER", f"{netns_link.host_ip}:{port}")
        remote_env = {**os.environ}

    # "Another machine" shares one /dev/shm among its own processes and none with the host: a holder process keeps
    # a mount namespace whose /dev/shm is a tmpfs of its own, and every remote process enters it and the netns.
    holder = processes.start(["ip", "netns", "exec", netns_link.name, "unshare", "--mount", "--propagation", "private",
                              "sh", "-c", f"mount -t tmpfs {netns_link.name} /dev/shm && exec sleep infinity"],
                             "remote-machine")
    made_by = time.monotonic() + 30
    while shm_source(holder.pid) != netns_link.name:
        assert holder.poll() is None and time.monotonic() < made_by, "the remote /dev/shm was not made"
        time.sleep(0.05)

    def remote(argv: list[str], name: str):
        """The remote fleet's processes run inside the namespace and the remote /dev/shm, as on another machine."""
        return processes.start(["nsenter", "-t", str(holder.pid), "--mount", "--net", "--", *argv], name,
                               env=remote_env)

    episodes = {LOCAL: 4, REMOTE: 4}
    graph = SharedTrainerGraph(processes, tmp_path, episodes, launchers={REMOTE: remote}, late=(REMOTE,))
    try:
        steps = {ns: episodes[ns] * SHARED[ns]["length"] for ns in SHARED}
        # The remote fleet joins once the trainer has learned: the latched weights its agents get first are learned.
        graph.spin_until(lambda: graph.weights[REMOTE] and graph.weights[REMOTE][-1].version > 0, 120,
                         f"learned weights on {REMOTE}'s topics")
        # Which weights the remote agents act on is read beside them, in the namespace: what matters here is
        # the versions they send, and the veth is proven by what the trainer learns.
        seen = tmp_path / "remote_actions.json"
        remote([sys.executable, str(Path(__file__).with_name("action_observer.py")), f"/{REMOTE}/robot1/action",
                str(seen)], "remote-action-observer")
        graph.start_agents(REMOTE)
        graph.spin_until(lambda: seen.exists() and json.loads(seen.read_text())["publishers"] > 0, 120,
                         "the observer to see the remote robot 1's actions")
        graph.start_world(REMOTE)
        graph.spin_until(lambda: graph.learned(REMOTE) > 0, 300, f"the first steps of {REMOTE}")
        remote = [proc for name, proc, _ in processes.procs if name.startswith(f"{REMOTE}-")]
        assert len(remote) == 1 + ROBOTS and all(proc.poll() is None for proc in remote)
        assert [shm_source(proc.pid) for proc in remote] == [netns_link.name] * len(remote), \
            "a remote process sees the host's /dev/shm: Fast DDS's shared memory could bypass the veth"
        assert shm_source(os.getpid()) != netns_link.name
        graph.spin_until(lambda: graph.learned(REMOTE) == steps[REMOTE], 300, f"every step of {REMOTE}")
        for ns, world in graph.worlds.items():
            graph.spin_until(lambda w=world: w.poll() is not None, 300, f"the world of {ns} to finish")
            assert world.returncode == 0, f"the world of {ns} failed"
        graph.spin_until(lambda: all(graph.learned(ns) == steps[ns] for ns in SHARED), 120,
                         f"the trainer to assemble each fleet's transitions {steps}")
        for ns in SHARED:
            final = graph.stats[ns][-1]
            assert (final.missing_transitions, final.misaligned_messages) == (0, 0), f"{ns}: lost or foreign data"
        graph.spin_until(lambda: len(json.loads(seen.read_text())["versions"]) == steps[REMOTE], 60,
                         f"the observer to have every remote action (it has {seen.read_text()[:300]})")
        assert min(json.loads(seen.read_text())["versions"]) > 0, "the remote agents act on learned weights only"
    finally:
        graph.probe.close()
