"""`twdrone sweep`: rows, resumption, local processes and a Dask cluster give the same figures."""
import argparse
import json
import os

import pytest

from twdrone_mav.cli import build_parser
from twdrone_mav.tools.sweep import main_sweep, parse_seeds, parse_variant, read_rows

SMALL = ["--set", "planner.K=128", "--set", "planner.k_aux=32", "--set", "planner.horizon=50",
         "--set", "scenario.duration=0.4"]
# what a run computes; host, pid, wall time and planning time depend on where it ran
TIMING = {"host", "pid", "wall_s", "plan_ms"}


def sweep(tmp_path, *extra):
    args = build_parser().parse_args(["sweep", "--config", "config/scenarios/posts.toml",
                                      "--seeds", "0-1", *SMALL, "--out", str(tmp_path), *extra])
    assert main_sweep(args) == 0
    return read_rows(tmp_path / "results.jsonl")


def figures(rows):
    return sorted((json.dumps({k: v for k, v in r.items() if k not in TIMING}, sort_keys=True)
                   for r in rows))


def test_parse_seeds_and_variants():
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("5") == [5]
    for bad in ("3-1", "x", "-2"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(bad)
    assert parse_variant('w:planner.w_du=[1.0, 2.0, 3.0, 4.0],link.output="torque"') == (
        "w", ["planner.w_du=[1.0, 2.0, 3.0, 4.0]", 'link.output="torque"'])
    with pytest.raises(argparse.ArgumentTypeError):
        parse_variant("nameonly")


def test_rows_resume_and_two_workers_equal_one(tmp_path):
    one = sweep(tmp_path / "one", "--workers", "1")
    assert [(r["scenario"], r["variant"], r["seed"]) for r in one] == [
        ("posts", "defaults", 0), ("posts", "defaults", 1)]
    for r in one:
        assert r["pid"] == os.getpid() and r["cycles"] == 20 and "energy_vs_hover" in r
    assert (tmp_path / "one" / "results.md").read_text().startswith("| scenario | variant |")
    assert (tmp_path / "one" / "figures.png").stat().st_size > 0
    again = sweep(tmp_path / "one", "--workers", "1")          # resumed: nothing runs again
    assert again == one
    two = sweep(tmp_path / "two", "--workers", "2")
    assert figures(two) == figures(one)
    assert all(r["pid"] != os.getpid() for r in two)


def test_dask_cluster_rows_come_from_its_worker(tmp_path):
    import distributed  # in the test extra (the `cluster` extra is the same Dask)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        worker_pids = set(client.run(os.getpid).values())
        rows = sweep(tmp_path, "--scheduler", cluster.scheduler_address)
    assert len(rows) == 2 and {r["pid"] for r in rows} == worker_pids
    assert figures(rows) == figures(sweep(tmp_path / "local", "--workers", "1"))


def test_a_realtime_sweep_runs_twdrone_sim_realtime_and_reports_overruns(tmp_path):
    """--realtime runs `twdrone sim --realtime` (a short run): its rows carry the overruns and the
    samples the anytime planner used, and results.md sums the overruns over the runs."""
    from twdrone_mav.settings import ConfigError
    args = build_parser().parse_args(["sweep", "--seeds", "0", "--realtime", "--out", str(tmp_path)])
    with pytest.raises(ConfigError, match="--realtime needs --mavlink"):
        main_sweep(args)
    rows = sweep(tmp_path / "rt", "--mavlink", "--realtime", "--workers", "1",
                 "--set", "planner.threads=1", "--seeds", "3")
    assert [r["seed"] for r in rows] == [3]   # the last --seeds wins
    r = rows[-1]
    assert "error" not in r, r
    assert r["overruns"] >= 0 and r["cycles"] == 20
    assert 0 < r["samples_used"]["min"] <= r["samples_used"]["p50"] <= 128
    assert r["battery_Wh"] > 0   # a --mavlink row: the SITL's battery, as summary.json says
    total = sum(x["overruns"] for x in rows)
    assert f"Real time: {total} overruns in {sum(x['cycles'] for x in rows)} cycles" in \
        (tmp_path / "rt" / "results.md").read_text()


def test_local_workers_share_the_cores_unless_threads_are_set():
    from twdrone_mav.tools.sweep import share_cores
    jobs = [{"overrides": []}, {"overrides": ["planner.K=500"]}, {"overrides": ["planner.threads = 2"]}]
    out = share_cores(jobs, workers=2, cpus=2)
    assert [j["overrides"] for j in out] == [["planner.threads=1"],
                                             ["planner.threads=1", "planner.K=500"],
                                             ["planner.threads = 2"]]
    assert share_cores(jobs[:1], workers=3, cpus=16)[0]["overrides"] == ["planner.threads=5"]
    assert share_cores(jobs[:1], workers=8, cpus=2)[0]["overrides"] == ["planner.threads=1"]
    assert jobs[0]["overrides"] == []   # the caller's jobs are not changed


def test_a_refused_course_is_a_row_classified_not_a_crash(tmp_path):
    """In process the harness raises GuideRefused (nothing flown): the row says so, is classified
    and fails the expectation; the sweep goes on."""
    args = build_parser().parse_args(["sweep", "--config", "tests/data/enclosed_goal.toml",
                                      "--config", "config/scenarios/posts.toml", "--seeds", "0",
                                      *SMALL, "--workers", "1", "--out", str(tmp_path)])
    assert main_sweep(args) == 0
    refused, posts = read_rows(tmp_path / "results.jsonl")
    assert refused["error"].startswith("GuideRefused") and refused["refused"] is True
    assert refused["failure"] == "no path found" and refused["reached_goal"] is False
    assert posts["expect"] == "drive" and posts["expect_met"] is False   # 0.4 s: not there yet
    assert posts["failure"] in ("stuck", "timed out") and "final_speed_m_s" in posts
    assert "no path found 1" in (tmp_path / "results.md").read_text()


def _row(scenario, **extra):
    return {"scenario": scenario, "variant": "defaults", "seed": 0, "reached_goal": True,
            "collided": False, "flight_time_s": 0.0, "energy_vs_hover": 0.02, "cycles": 500,
            "roughness": {"rms_dtheta_rad": 0.01, "rms_df_N": 0.05}, "saturated_fraction": 0.0,
            "ess": {"p50": 75}, "plan_ms": {"p50": 5.0}, **extra}


def test_the_table_gives_the_battery_wh_where_rows_have_it_else_a_dash():
    from twdrone_mav.tools.sweep import markdown
    rows = [_row("mavlink", battery_Wh=0.09), _row("mavlink", battery_Wh=0.11),
            _row("in_process"), _row("no_battery", battery_Wh=None)]
    lines = markdown(rows).splitlines()
    head = [c.strip() for c in lines[0].split("|")]
    col = head.index("battery Wh")
    cells = {line.split("|")[1].strip(): line.split("|")[col].strip() for line in lines[2:5]}
    assert cells == {"mavlink": "0.1", "in_process": "-", "no_battery": "-"}
