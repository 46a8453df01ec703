"""Starting tdec's executables as OS processes: domain isolation, `ros2 run` resolution, clean stops.

Used by ``tdec graph`` and by the test suite, so both isolate and stop processes the same way.

* ``acquire_domain`` holds an exclusive ROS_DOMAIN_ID with an flock on a file in the system temp
  dir for as long as the caller lives: two graphs, or two test suites, on one machine never share
  a domain.
* ``executable_path`` resolves an executable exactly as ``ros2 run`` does:
  ``<ament prefix of the package>/lib/<package>/<executable>`` (ros2cli is not installable from
  PyPI, so this is what stands in for it here).
* ``ProcessGroup`` starts children in their own sessions with their output in log files, asks the
  kernel to SIGTERM them if the parent dies (no orphans even if the parent is killed), and stops
  them with SIGINT (all at once, so they shut down in parallel), escalating to SIGKILL.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import signal
import subprocess
import tempfile
from pathlib import Path

# Fast DDS maps a domain id to UDP ports; ids 1..100 stay well inside the valid range (0..232).
DOMAIN_IDS = range(1, 101)
_LOCK_DIR = Path(tempfile.gettempdir()) / "tdec-ros-domains"
_PR_SET_PDEATHSIG = 1


class DomainLease:
    """An exclusive ROS_DOMAIN_ID, held until :meth:`release` (or process exit)."""

    def __init__(self, domain: int, fd: int) -> None:
        self.domain = domain
        self._fd = fd

    def release(self) -> None:
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1


def acquire_domain() -> DomainLease:
    """Lock a domain id that no other tdec process on this machine holds."""
    _LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_IDS)
    for offset in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + offset) % len(DOMAIN_IDS)]
        fd = os.open(_LOCK_DIR / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return DomainLease(domain, fd)
    raise RuntimeError(f"every ROS domain id in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} is held by another process")


def executable_path(package: str, executable: str) -> Path:
    """Where `ros2 run <package> <executable>` finds the program."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix(package)) / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"ros2 run {package} {executable}: no executable at {path}")
    return path


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the parent dies, so no child outlives it."""
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class ProcessGroup:
    """Child processes with log files, stopped in reverse start order."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def ros2_run(self, package: str, executable: str, *args: str, name: str | None = None) -> subprocess.Popen:
        """Start `ros2 run <package> <executable> <args>` as its own OS process."""
        return self.start([str(executable_path(package, executable)), *args], name=name or executable)

    def start(self, argv: list[str], name: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start ``argv`` with the group's environment (or ``env``), its output in ``<log_dir>/<name>.log``."""
        log = self.log_dir / f"{name}.log"
        if log.exists():
            log = self.log_dir / f"{name}-{len(self.procs)}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env or self.env,
                                    start_new_session=True, preexec_fn=_die_with_parent)
        self.procs.append((name, proc, log))
        return proc

    def log_of(self, proc: subprocess.Popen) -> str:
        for _, candidate, log in self.procs:
            if candidate is proc:
                return log.read_text(errors="replace")
        raise KeyError("not a process of this group")

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Send ``sig`` and wait; SIGKILL after ``timeout`` seconds. Returns the exit code."""
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def stop_all(self, timeout: float = 15.0) -> None:
        """SIGINT to every child at once (each shuts down in parallel), then wait; SIGKILL after ``timeout``."""
        running = [proc for _, proc, _ in reversed(self.procs) if proc.poll() is None]
        for proc in running:
            proc.send_signal(signal.SIGINT)
        for proc in running:
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def dump_logs(self, tail: int = 4000) -> str:
        return "\n".join(f"--- {log.name}\n{log.read_text(errors='replace')[-tail:]}" for _, _, log in self.procs)
