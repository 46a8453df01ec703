"""`tdec reproduce` on a two-node Ray cluster started here: same results as serial, and a killed worker.

The cluster is two ``ray start`` processes on this machine, a head at 127.0.0.2 and a second node at
127.0.0.3 (loopback addresses Ray does not rewrite to the machine's outward address), each with one
CPU, its own temporary directory, no dashboard, metrics or usage statistics, and a token of its own.
Every process the test starts is ended by its pid at the end, and none may be left.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tdec_policy.cli import main
from tdec_policy.core import reproduce

RAY = str(Path(sys.executable).with_name("ray"))
SWEEP = ["--sim", "A", "--algos", "maq_tdec,maq", "--runs", "2", "--budget", "0.004", "--slices", "2",
         "--test-trials", "20", "--select-trials", "20"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def tree(pid: int) -> list[int]:
    """``pid`` and all its descendants."""
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo.extend(children(p))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


class Cluster:
    """Head and second node, each a blocking `ray start` in a session of its own."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.address = f"127.0.0.2:{self.port}"
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_enable_metrics_collection": "0",
                    "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
        self.procs: list[subprocess.Popen] = []
        self.known: set[int] = set()

    def _start(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("w")
        proc = subprocess.Popen([RAY, "start", "--block", "--num-cpus=1", f"--temp-dir={self.tmp / 'ray'}",
                                 "--disable-usage-stats", "--object-store-memory=100000000",
                                 f"--dashboard-agent-listen-port={free_port()}", *args],
                                env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(proc)
        return proc

    def start(self) -> None:
        self._start("head", "--head", "--node-ip-address=127.0.0.2", f"--port={self.port}",
                    f"--ray-client-server-port={free_port()}", "--include-dashboard=false")
        self.wait_for_cpus(1)
        self.node = self._start("node", f"--address={self.address}", "--node-ip-address=127.0.0.3")
        self.wait_for_cpus(2)

    def wait_for_cpus(self, cpus: int, timeout: float = 90) -> None:
        probe = (f"import ray; ray.init(address={self.address!r}, logging_level='ERROR'); "
                 "print(int(ray.cluster_resources().get('CPU', 0)))")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert all(p.poll() is None for p in self.procs), (self.tmp / "head.log").read_text()[-2000:]
            r = subprocess.run([sys.executable, "-c", probe], env=self.env, capture_output=True, text=True, timeout=60)
            if r.returncode == 0 and r.stdout.strip().splitlines()[-1] == str(cpus):
                return
            time.sleep(0.5)
        raise TimeoutError(f"the Ray cluster did not reach {cpus} CPUs")

    def remember(self) -> None:
        for proc in self.procs:
            self.known.update(tree(proc.pid))

    def node_raylet(self) -> int:
        return next(p for p in tree(self.node.pid) if "raylet/raylet" in cmdline(p))

    def stop(self) -> None:
        """SIGKILL every process of both nodes by pid, until none is left."""
        deadline = time.monotonic() + 30
        while True:
            self.remember()
            living = [p for p in self.known if alive(p)]
            if not living or time.monotonic() > deadline:
                break
            for p in living:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p, signal.SIGKILL)
            time.sleep(0.2)
        for proc in self.procs:
            proc.wait(timeout=10)
        assert not [p for p in self.known if alive(p)], "Ray processes left behind"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(path)
    yield path
    if old is None:
        del os.environ["XDG_CACHE_HOME"]
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory, cache: Path) -> Path:
    out = tmp_path_factory.mktemp("serial") / "sweep"
    assert main(["reproduce", *SWEEP, "--workers", "0", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    tmp = Path(tempfile.mkdtemp(prefix="tdray", dir="/tmp"))  # short: Ray's socket paths live under it
    c = Cluster(tmp)
    try:
        c.start()
        yield c
    finally:
        c.stop()
        shutil.rmtree(tmp, ignore_errors=True)


def reproduce_on(cluster: Cluster, out: Path, cache: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tdec_policy.cli", "reproduce", *SWEEP, "--address",
                             cluster.address, "--out", str(out)],
                            env={**cluster.env, "XDG_CACHE_HOME": str(cache)}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def assert_same_results(a: Path, b: Path) -> None:
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    for r in (ra, rb):
        r.pop("cost"), r.pop("train_cpu_hours")  # CPU time differs between runs of the same work
    assert ra == rb
    for algo in ("maq_tdec", "maq"):
        for seed in (1, 2):
            run = Path(algo) / f"seed_{seed}"
            assert (b / run / "summary.json").is_file()
            assert reproduce.eval_rows(a / run) == reproduce.eval_rows(b / run)


def test_sweep_on_a_two_node_cluster_matches_the_serial_sweep(cluster: Cluster, serial: Path, cache: Path,
                                                              tmp_path: Path) -> None:
    proc = reproduce_on(cluster, tmp_path / "sweep", cache)
    output, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, output[-3000:]
    assert "speed-up over the same tasks one after another" in output and "on 2 worker(s)" in output
    assert_same_results(serial, tmp_path / "sweep")
    nodes = {s["node"] for algo in ("maq_tdec", "maq") for seed in (1, 2)
             for s in json.loads((tmp_path / "sweep" / algo / f"seed_{seed}" / "slices.json").read_text())}
    assert len(nodes) == 2 and None not in nodes  # both nodes trained slices


def test_sweep_completes_when_a_worker_is_killed_mid_sweep(cluster: Cluster, serial: Path, cache: Path,
                                                           tmp_path: Path) -> None:
    proc = reproduce_on(cluster, tmp_path / "sweep", cache)
    killed = None
    deadline = time.monotonic() + 240
    try:
        raylet = cluster.node_raylet()
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            for pid in children(raylet):  # a worker of the second node while it trains a slice
                if cmdline(pid).startswith("ray::run_slice"):
                    os.kill(pid, signal.SIGKILL)
                    killed = pid
                    break
            time.sleep(0.01)
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no slice ran on the second node"
    assert proc.returncode == 0, output[-3000:]
    assert_same_results(serial, tmp_path / "sweep")  # the killed slice ran again, from the same files
