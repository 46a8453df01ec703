"""The benchmark script runs end to end and prints one row per world."""

from __future__ import annotations

from tdec_sim.core import bench


def test_bench_prints_the_table(capsys):
    bench.main(["--seconds", "0.01", "--agents", "3"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:2] == ["world", "N"]
    rows = [line for line in out if line.startswith(("navigation", "dynamic_targets", "treasure_hunt"))]
    assert len(rows) == 3
    assert "x" in rows[0].split()[-1]  # mpe2 is installed here, so there is a ratio
    assert all(float(row.split()[-3]) > 0 for row in rows)  # the tdec steps/s column
