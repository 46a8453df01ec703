"""The benchmark script runs end to end and prints one row per world."""

from __future__ import annotations

from tdec_sim.core import bench


def test_bench_prints_the_table(capsys):
    bench.main(["--seconds", "0.01", "--agents", "3"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:2] == ["world", "N"]
    rows = [line for line in out if line.startswith(("navigation", "dynamic_targets", "treasure_hunt", "obstacles"))]
    assert len(rows) == 5
    assert [row.split()[-4] for row in rows if row.startswith("obstacles")] == ["4", "8"]  # the N column
    assert "x" in rows[0].split()[-1]  # mpe2 is installed here, so there is a ratio
    assert all(float(row.split()[-3]) > 0 for row in rows)  # the tdec steps/s column


def test_world_rates_time_the_walls_beside_b_in_one_run():
    rows = bench.world_rates(seconds=0.2, rounds=2)["rows"]
    assert [(r["world"], r["N"]) for r in rows] == [("navigation", 3), ("obstacles", 4), ("obstacles", 8)]
    assert rows[0]["ratio_to_b"] == 1.0
    assert all(r["steps_per_s"] > 0 and r["ratio_to_b"] == r["steps_per_s"] / rows[0]["steps_per_s"] for r in rows)
