"""`twdrone bench`: its rows and the outlier flag (timing itself is never asserted)."""
from twdrone_mav.tools.bench import flag_outliers, run_bench


def test_flag_outliers_marks_the_row_out_of_line():
    rows = [{"ns_per_sample_step": v} for v in (20.0, 18.0, 19.0, 31.0)]
    flag_outliers(rows)
    assert [r["outlier"] for r in rows] == [False, False, False, True]


def test_quick_bench_rows():
    rows = run_bench(repeats=2, quick=True, threads=1)
    assert [(r["impl"], r["K"], r["T"]) for r in rows] == [("numba", 500, 50), ("numba", 1500, 50),
                                                           ("numpy", 500, 50)]
    for r in rows:
        assert 0 < r["min_ms"] <= r["p50_ms"] <= r["p99_ms"] and r["spread"] >= 1.0
        # from the unrounded median: agrees with the rounded p50 to its rounding
        assert abs(r["ns_per_sample_step"] - r["p50_ms"] * 1e6 / (r["K"] * r["T"])) \
            <= 0.0005 * 1e6 / (r["K"] * r["T"]) + 0.01
    assert all("outlier" in r for r in rows[:2]) and rows[0]["threads"] == 1


def test_quick_bench_on_float32_lanes_says_so():
    rows = run_bench(repeats=2, quick=True, threads=1, precision="float32")
    assert [r["precision"] for r in rows if r["impl"] == "numba"] == ["float32", "float32"]


def test_sensing_bench_rows_name_the_map_and_their_ratio():
    """`twdrone bench --sensing`: the same K and T without a map, with one, with movers too."""
    from twdrone_mav.tools.bench import time_sensed
    rows = time_sensed(200, 20, 2, threads=1)
    assert [r["sensing"] for r in rows] == ["no map", "map", "map + 2 movers"]
    assert rows[0]["vs_no_map"] == 1.0 and all(r["p50_ms"] > 0 and r["K"] == 200 for r in rows)
