"""Fixtures shared by every test directory: ROS domain isolation and `ros2 run`-style launching.

Each test that starts ROS holds an exclusive ROS_DOMAIN_ID for its whole duration, taken with an
flock on a file under the system temp dir, so two suites on one machine (two CI runs, a developer
and CI) never share a domain, and no test waits on a fixed sleep for discovery.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

# Fast DDS maps a domain id to UDP ports; ids 1..100 stay well inside the valid range (0..232).
_DOMAIN_IDS = range(1, 101)
_LOCK_DIR = Path(tempfile.gettempdir()) / "tdec-ros-domains"


def _acquire_domain() -> tuple[int, int]:
    """Lock and return a free domain id with its lock file descriptor."""
    _LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % len(_DOMAIN_IDS)
    for offset in range(len(_DOMAIN_IDS)):
        domain = _DOMAIN_IDS[(start + offset) % len(_DOMAIN_IDS)]
        fd = os.open(_LOCK_DIR / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return domain, fd
    raise RuntimeError("every ROS domain id in 1..100 is held by another test process")


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """An exclusive ROS_DOMAIN_ID, exported to this process and every child it starts."""
    domain, fd = _acquire_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        yield domain
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def executable_path(package: str, executable: str) -> Path:
    """Resolve an executable the way `ros2 run` does: <prefix of package>/lib/<package>/<executable>."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix(package)) / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"ros2 run {package} {executable}: no executable at {path}")
    return path


class Processes:
    """Child processes started by a test; all are stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self._log_dir = log_dir
        self._procs: list[tuple[subprocess.Popen, Path]] = []

    def ros2_run(self, package: str, executable: str, *args: str, name: str | None = None) -> subprocess.Popen:
        """Start `ros2 run <package> <executable> <args>` as its own OS process, output to a log file."""
        return self.start([str(executable_path(package, executable)), *args], name=name or executable)

    def start(self, argv: list[str], name: str) -> subprocess.Popen:
        log = self._log_dir / f"{name}-{len(self._procs)}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self._procs.append((proc, log))
        return proc

    def log_of(self, proc: subprocess.Popen) -> str:
        for candidate, log in self._procs:
            if candidate is proc:
                return log.read_text(errors="replace")
        raise KeyError("not a process of this fixture")

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait; escalate to SIGKILL after ``timeout`` seconds."""
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def stop_all(self) -> None:
        for proc, _ in reversed(self._procs):
            self.stop(proc)

    def dump_logs(self) -> str:
        return "\n".join(f"--- {log.name}\n{log.read_text(errors='replace')[-4000:]}" for _, log in self._procs)


@pytest.fixture
def processes(ros_domain: int, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Processes]:
    """Start ROS executables in separate processes on this test's own domain; logs shown on failure."""
    procs = Processes(tmp_path)
    try:
        yield procs
    finally:
        procs.stop_all()
        report = getattr(request.node, "rep_call", None)
        if report is not None and report.failed:
            sys.stderr.write(procs.dump_logs())


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    """Keep each phase's report on the item so fixtures can print process logs on failure."""
    report = yield
    setattr(item, f"rep_{report.when}", report)
    return report


def wait_until(condition: Callable[[], bool], timeout: float, spin: Callable[[], None] | None = None,
               what: str = "condition") -> None:
    """Poll ``condition`` (spinning ``spin`` between polls) until true; fail with ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.01)
