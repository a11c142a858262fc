"""`twdrone sweep`: scenarios x variants x seeds, one JSON row per run in OUT/results.jsonl.

    twdrone sweep [--config F ...] [--scenarios DIR] --seeds A-B [--set k=v ...]
                  [--variant NAME:k=v,...] [--workers N | --scheduler tcp://HOST:PORT]
                  [--mavlink [--realtime]] --out DIR

A run is one config (a --config file, or each *.toml of --scenarios) with the --set overrides
and one variant's overrides, at one seed. In process by default (the harness: planner +
attitude law + the SITL's plant, no MAVLink), or `--mavlink`: `twdrone sim` as a subprocess
(lockstep; `--realtime` as well: on the wall clock, and the rows then carry the overruns, the
samples the anytime planner used and the loop jitter).
Runs go to local processes (`--workers`, default every core) or to a Dask cluster
(`--scheduler`, the optional `cluster` extra). Resumable: a row already in results.jsonl (same
scenario, variant, seed) is not run again. At the end OUT/results.md holds a table (one line per
scenario and variant) and OUT/figures.png the figures across seeds.

Every row is judged (evidence/expectations.py): `expect` (the scenario's expect.behaviour),
`expect_met` (true, false, or null without an expectation) with `expect_why`, and `failure`
(null, or the failure's class); results.md counts both.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import GuideRefused
from ..evidence.expectations import FAILURES, expect_met, failure
from ..evidence.stats import percentiles
from ..settings import ConfigError, load_config

ROW_KEYS = ("reached_goal", "final_distance_m", "final_speed_m_s", "collided", "collisions", "min_clearance_m",
            "max_altitude_m", "flight_time_s", "cycles", "plan_ms", "ess", "roughness",
            "saturated_fraction", "energy_vs_hover", "ground_fraction")
REALTIME_KEYS = ("overruns", "samples_used", "loop_jitter_ms")   # only real time has them
RUN_TIMEOUT_S = 600   # a `twdrone sim` run (10 s of flight) that takes longer has hung
TABLE = [("success", "success"), ("collided", "collided"), ("flight_time_s", "flight s"),
         ("energy_vs_hover", "energy vs hover"), ("battery_Wh", "battery Wh"),
         ("rms_dtheta_rad", "RMS d theta rad"),
         ("rms_df_N", "RMS d f N"), ("saturated_fraction", "at limit"), ("ess_p50", "ESS p50"),
         ("plan_ms_p50", "plan ms p50")]


def parse_seeds(text: str) -> list[int]:
    """'A-B' (inclusive) or 'N' -> the seeds."""
    a, sep, b = text.partition("-")
    try:
        lo, hi = int(a), int(b) if sep else int(a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes A-B or N (got {text!r})") from None
    if lo < 0 or hi < lo:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: need 0 <= A <= B")
    return list(range(lo, hi + 1))


def parse_variant(text: str) -> tuple[str, list[str]]:
    """'NAME:KEY=VAL,KEY=VAL' -> (NAME, [...]); commas inside [...] or quotes stay."""
    name, sep, rest = text.partition(":")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"--variant {text!r}: expected NAME:KEY=VAL,...")
    items, depth, quote, cur = [], 0, None, ""
    for ch in rest:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        cur += ch
    items.append(cur)
    overrides = [i.strip() for i in items if i.strip()]
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise argparse.ArgumentTypeError(f"--variant {name!r}: {bad[0]!r} is not KEY=VAL")
    return name.strip(), overrides


def run_job(job: dict) -> dict:
    """One run -> its row (runs in a worker process: local or a Dask worker)."""
    t0 = time.perf_counter()
    overrides = [*job["overrides"], f"planner.seed={job['seed']}"]
    if job["mavlink"]:
        figures = _run_mavlink(job, overrides)
    else:
        figures = _run_in_process(job, overrides)
    return {"scenario": job["scenario"], "variant": job["variant"], "seed": job["seed"],
            **figures, **verdict(job.get("expect", ""), figures), "host": socket.gethostname(),
            "pid": os.getpid(), "wall_s": round(time.perf_counter() - t0, 2)}


def verdict(behaviour: str, figures: dict) -> dict:
    """A row's judgement: the expectation, whether it was met and why not, the failure class."""
    met, why = expect_met(behaviour, figures)
    return {"expect": behaviour, "expect_met": met, "expect_why": why, "failure": failure(figures)}


def _run_in_process(job, overrides) -> dict:
    from .harness import run_closed_loop
    cfg = load_config(job["config"], overrides)
    try:
        r = run_closed_loop(cfg, seed=job["seed"])
    except GuideRefused as exc:   # as `twdrone sim` reports it (exit 1, nothing flown)
        return {"error": f"GuideRefused: {exc}", "refused": True, "reached_goal": False}
    plan = np.asarray(r.plan_ms)
    return {"reached_goal": r.reached_goal, "final_distance_m": r.final_distance,
            "final_speed_m_s": r.final_speed,
            "collided": r.collisions > 0, "collisions": r.collisions,
            "min_clearance_m": r.min_clearance, "max_altitude_m": r.max_altitude,
            "flight_time_s": r.flight_time, "cycles": r.cycles,
            "plan_ms": {**percentiles(plan), "max": float(plan.max())}, **r.quality}


def _run_mavlink(job, overrides) -> dict:
    out = Path(job["out"]) / "runs" / job["scenario"] / job["variant"] / f"seed{job['seed']}"
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), "--quiet",
           "--no-plots", "--config", job["config"], *(["--realtime"] if job.get("realtime") else [])]
    # a sweep row is the mission's outcome at the end of its duration, as lockstep's and the
    # in-process rows are: a real-time run's own set-down after it (control/set_down.py, tested
    # by tests/test_control_set_down.py) would move the vehicle before the truth is read
    cmd += ["--set", "safety.set_down=false"]
    for o in overrides:
        cmd += ["--set", o]
    (out / "summary.json").unlink(missing_ok=True)   # never report an earlier run's result
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"error": f"twdrone sim ran past {RUN_TIMEOUT_S} s and was stopped"}
    if proc.returncode != 0:
        why = (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
        return {"error": why, "reached_goal": False,
                **({"refused": True} if why.startswith("GuideRefused") else {})}
    s = json.loads((out / "summary.json").read_text())
    return {**{k: s[k] for k in (*ROW_KEYS, *REALTIME_KEYS) if k in s},
            "battery_Wh": (s.get("battery") or {}).get("used_Wh"),   # None: no battery reported
            "log_bytes": s["log"]["bytes"], "duration_s": s["duration_s"]}


def jobs_for(args) -> list[dict]:
    configs = [Path(c) for c in args.config]
    if args.scenarios:
        configs += sorted(Path(args.scenarios).glob("*.toml"))
    if not configs:
        from ..settings import DEFAULT_CONFIG
        configs = [DEFAULT_CONFIG]
    variants = args.variant or [("defaults", [])]
    expect = {}
    for c in configs:  # a bad config is an error before anything runs
        for name, ov in variants:
            cfg = load_config(c, [*args.overrides, *ov])
            expect[c, name] = cfg.expect.behaviour
            if cfg.sitl.plant != "paper" and not args.mavlink:  # in process: the paper's vehicle
                raise ConfigError(f"sitl.plant = {cfg.sitl.plant!r} ({c.name}, variant {name}) "
                                  "needs --mavlink: in process the sweep flies the paper's plant")
    return [{"config": str(c.resolve()), "scenario": c.stem, "variant": name, "seed": seed,
             "overrides": [*args.overrides, *ov], "mavlink": args.mavlink,
             "expect": expect[c, name],
             "realtime": args.realtime,
             "out": str(Path(args.out).resolve())}
            for c in configs for name, ov in variants for seed in args.seeds]


def share_cores(jobs: list[dict], workers: int, cpus: int) -> list[dict]:
    """Local workers split the cores: each run's planner gets cpus // workers threads (at least
    1) unless its overrides set planner.threads. N workers each planning on every core would
    wait at their parallel barriers for each other (plan ms 23 instead of 3 with 2 workers on 2
    cores); the figures do not depend on the thread count, only the plan ms do."""
    share = f"planner.threads={max(1, cpus // max(workers, 1))}"
    return [j if any(o.replace(" ", "").startswith("planner.threads=") for o in j["overrides"])
            else {**j, "overrides": [share, *j["overrides"]]} for j in jobs]


def read_rows(path: Path) -> list[dict]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                rows.append(json.loads(line))
    return rows


def execute(jobs, workers: int, scheduler: str | None):
    """Yield rows as runs finish: Dask futures, local processes, or (1 worker) in this process."""
    if scheduler:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise ConfigError("--scheduler needs Dask: pip install 'twdrone-mav[cluster]'") from None
        with Client(scheduler) as client:
            for fut in as_completed(client.map(run_job, jobs, pure=False)):
                yield fut.result()
        return
    if workers <= 1:
        for job in jobs:
            yield run_job(job)
        return
    import multiprocessing
    ctx = multiprocessing.get_context("spawn")  # numba's threads do not survive fork
    with ctx.Pool(workers) as pool:
        yield from pool.imap_unordered(run_job, jobs)


def flat(row: dict) -> dict:
    """A row's figures as plain numbers, for the table and the plots."""
    out = {"success": bool(row.get("reached_goal")) and not row.get("collided")}
    if "error" in row:
        return out
    out.update({"collided": bool(row["collided"]), "flight_time_s": row["flight_time_s"],
                "energy_vs_hover": row["energy_vs_hover"],
                "rms_dtheta_rad": row["roughness"]["rms_dtheta_rad"],
                "rms_df_N": row["roughness"]["rms_df_N"],
                "saturated_fraction": row["saturated_fraction"], "ess_p50": row["ess"]["p50"],
                "plan_ms_p50": row["plan_ms"]["p50"]})
    if row.get("battery_Wh") is not None:   # --mavlink rows with the SITL's battery (else "-")
        out["battery_Wh"] = row["battery_Wh"]
    if "overruns" in row:
        out["overrun_pct"] = 100.0 * row["overruns"] / max(row["cycles"], 1)
    if "samples_used" in row:
        out["samples_used_p50"] = row["samples_used"]["p50"]
    return out


def markdown(rows: list[dict]) -> str:
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["variant"]), []).append(flat(r))
    head = "| scenario | variant | " + " | ".join(label for _, label in TABLE) + " |"
    head += " expect met | failures |"
    lines = [head, "|" + "---|" * (len(TABLE) + 4)]
    judged: dict = {}
    for r in rows:
        judged.setdefault((r["scenario"], r["variant"]), []).append(r)
    for (sc, var), fs in groups.items():
        n = len(fs)
        cells = [f"{sum(f['success'] for f in fs)}/{n}",
                 f"{sum(f.get('collided', False) for f in fs)}/{n}"]
        for key, _ in TABLE[2:]:
            vals = [f[key] for f in fs if key in f]
            cells.append(f"{np.median(vals):.3g}" if vals else "-")
        cells += [expect_cell(judged[sc, var]), failures_cell(judged[sc, var])]
        lines.append(f"| {sc} | {var} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + ("\n\nCells: successes and collisions over seeds; medians elsewhere; "
                               "expect met: of the runs whose scenario has an `[expect]` (- none, "
                               "or rows older than the check); failures: their classes.\n")
    text += totals(rows)
    realtime = [r for r in rows if "overruns" in r]
    if realtime:   # real time: the overruns over all runs, the worst run, the samples used
        over, cycles = sum(r["overruns"] for r in realtime), sum(r["cycles"] for r in realtime)
        worst = max(realtime, key=lambda r: r["overruns"] / max(r["cycles"], 1))
        used = [r["samples_used"]["p50"] for r in realtime if "samples_used" in r]
        text += (f"\nReal time: {over} overruns in {cycles} cycles ({100.0 * over / max(cycles, 1):.2f} %),"
                 f" worst run {worst['overruns']}/{worst['cycles']} (seed {worst['seed']})"
                 + (f"; samples used per cycle, median of the runs' medians {np.median(used):.0f}"
                    if used else "") + ".\n")
    return text


def expect_cell(rows: list[dict]) -> str:
    judged = [r["expect_met"] for r in rows if r.get("expect_met") is not None]
    return f"{sum(judged)}/{len(judged)}" if judged else "-"


def failures_cell(rows: list[dict]) -> str:
    """'stuck 2, collided 1' (the classes of FAILURES that occur), '-' for none."""
    counts = [(c, sum(r.get("failure") == c for r in rows)) for c in FAILURES]
    return ", ".join(f"{c} {k}" for c, k in counts if k) or "-"


def totals(rows: list[dict]) -> str:
    """The sweep's success rate, expectations met and failure classes over all its rows (only
    for rows that carry the verdict)."""
    judged = [r for r in rows if "failure" in r]
    if not judged:
        return ""
    ok = sum(r["failure"] is None for r in judged)
    return (f"\nAll {len(judged)} runs: {ok}/{len(judged)} succeeded "
            f"({100.0 * ok / len(judged):.0f} %); expectations met {expect_cell(judged)}; "
            f"failures: {failures_cell(judged)}.\n")


def figures(rows: list[dict], path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = [k for k, _ in TABLE[2:]]
    groups: dict = {}
    for r in rows:
        groups.setdefault(f"{r['scenario']}/{r['variant']}", []).append(flat(r))
    fig, axes = plt.subplots(len(keys), 1, figsize=(max(6, 0.6 * len(groups) + 3), 2 * len(keys)),
                             sharex=True)
    for ax, key in zip(axes, keys):
        for i, fs in enumerate(groups.values()):
            vals = [f[key] for f in fs if key in f]
            ax.plot([i] * len(vals), vals, "o", alpha=0.6)
        ax.set_ylabel(dict(TABLE)[key], fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xticks(range(len(groups)), list(groups), rotation=60, ha="right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main_sweep(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.jsonl"
    if args.realtime and not args.mavlink:
        raise ConfigError("--realtime needs --mavlink (in process, runs are lockstep)")
    jobs = jobs_for(args)
    done = {(r["scenario"], r["variant"], r["seed"]) for r in read_rows(results)}
    todo = [j for j in jobs if (j["scenario"], j["variant"], j["seed"]) not in done]
    print(f"sweep: {len(jobs)} runs, {len(jobs) - len(todo)} already in {results}, "
          f"{len(todo)} to run", file=sys.stderr)
    workers = args.workers or os.cpu_count() or 1
    if not args.scheduler:
        todo = share_cores(todo, workers, os.cpu_count() or 1)
    t0 = time.monotonic()
    with results.open("a") as f:
        for n, row in enumerate(execute(todo, workers, args.scheduler), 1):
            f.write(json.dumps(row) + "\n")
            f.flush()
            eta = (time.monotonic() - t0) / n * (len(todo) - n)
            print(f"\r[{n}/{len(todo)}] {row['scenario']} {row['variant']} seed {row['seed']}: "
                  f"{'ok' if flat(row)['success'] else 'FAIL'}  (eta {eta:.0f} s)   ",
                  end="", file=sys.stderr, flush=True)
    if todo:
        print(file=sys.stderr)
    keys = {(j["scenario"], j["variant"], j["seed"]) for j in jobs}
    rows = [r for r in read_rows(results) if (r["scenario"], r["variant"], r["seed"]) in keys]
    (out / "results.md").write_text(markdown(rows))
    figures(rows, out / "figures.png")
    print(markdown(rows))
    return 0


def add_arguments(p):
    p.add_argument("--config", action="append", default=[], help="a config to run (repeatable)")
    p.add_argument("--scenarios", default=None, metavar="DIR", help="run every DIR/*.toml")
    p.add_argument("--seeds", type=parse_seeds, required=True, metavar="A-B")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--variant", action="append", type=parse_variant, default=None,
                   metavar="NAME:KEY=VAL,...", help="a variant (repeatable; default: defaults)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=0, help="local processes (default: every core)")
    g.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="a Dask distributed scheduler")
    p.add_argument("--mavlink", action="store_true", help="each run as `twdrone sim` over MAVLink")
    p.add_argument("--realtime", action="store_true",
                   help="with --mavlink: `twdrone sim --realtime` (wall clock, anytime planning)")
    p.add_argument("--out", required=True, help="output folder (results.jsonl, results.md)")
