"""`tdec bench` prints the world with walls beside B, with the ratios measured in the same run."""

from __future__ import annotations

from tdec_policy.core import bench


def test_bench_offers_the_world_rates_and_prints_them_with_their_ratios() -> None:
    assert "worlds" in bench.BENCHMARKS
    rows = [{"world": "navigation", "N": 3, "steps_per_s": 9000.0, "ratio_to_b": 1.0},
            {"world": "obstacles", "N": 4, "steps_per_s": 3000.0, "ratio_to_b": 1 / 3},
            {"world": "obstacles", "N": 8, "steps_per_s": 1800.0, "ratio_to_b": 0.2}]
    lines = bench.format_results({"worlds": {"rows": rows}}).splitlines()
    assert lines[0].startswith("headless world steps/s")
    assert "navigation (B)" in lines[1] and "9000 steps/s" in lines[1] and "1.00x B's" in lines[1]
    assert "obstacles (random maps, 32 beams)  N=4:    3000 steps/s  0.33x B's" in lines[2]
    assert "N=8:    1800 steps/s  0.20x B's" in lines[3]
