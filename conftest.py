"""Fixtures shared by every test directory: ROS domain isolation and `ros2 run`-style processes.

Each test that starts ROS holds an exclusive ROS_DOMAIN_ID for its whole duration (an flock
lease from ``tdec_policy.ros.launching``), so two suites on one machine never share a domain, and its
child processes are started exactly the way `ros2 run` resolves them. No test waits on a fixed
sleep for discovery: waits are on matched endpoints or on the messages themselves.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tdec_policy.ros.launching import ProcessGroup, acquire_domain
from tdec_sim.ros.plumbing import use_dds_profile

# This process's probes and every process a test starts use the Fast DDS profile the nodes use.
use_dds_profile()


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """An exclusive ROS_DOMAIN_ID, exported to this process and every child it starts."""
    lease = acquire_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(lease.domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        yield lease.domain
    finally:
        lease.release()


@pytest.fixture
def processes(ros_domain: int, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[ProcessGroup]:
    """Start ROS executables as separate processes on this test's domain; their logs are shown on failure."""
    group = ProcessGroup(tmp_path / "logs")
    try:
        yield group
    finally:
        group.stop_all()
        report = getattr(request.node, "rep_call", None)
        if report is not None and report.failed:
            sys.stderr.write(group.dump_logs())


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    """Keep each phase's report on the item so fixtures can print process logs on failure."""
    report = yield
    setattr(item, f"rep_{report.when}", report)
    return report
