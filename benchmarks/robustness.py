"""Robustness of the controller on the realistic SITL (docs/results.md: Robustness).

For each config file given (default: the scenario library config/scenarios/*.toml, paper first):

1. an identification flight: `twdrone sim` (MAVLink lockstep) under sitl.profile = "realistic"
   with the config's nominal model, planner and SITL seed ID_SEED; `twdrone identify` on its
   log gives the planner's model (attitude.k_eta, k_eta_dot, model.thrust_scale, delay_s);
2. the scenario table: SEEDS seeds (planner seed = sitl.seed = s) under realistic with the
   identified model, and with the nominal model for comparison; in process
   (twdrone_mav.tools.harness), or over MAVLink lockstep with --mavlink;
3. for the first config only, one sweep per effect with the identified model of step 1 fixed:
   true mass / config mass, steady wind speed (across the track, +y), telemetry delay, position
   noise, rolling resistance (every other effect at its realistic value).

    python benchmarks/robustness.py [--configs F ...] [--seeds 10] [--mavlink] [--no-sweeps]
                                    [--out benchmarks/results/robustness]

Writes OUT/results.jsonl (one row per run, each with its provenance: benchmarks/provenance.py),
OUT/identified.json (with the provenance of its writing) and OUT/tables.md (docs/results.md's
tables). A run succeeds when it reaches the goal (within 0.1 m, below 0.05 m/s) without entering
an inflated obstacle.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from provenance import describe, provenance, stamp  # noqa: E402
from twdrone_mav.tools.identify import identify_log  # noqa: E402
from twdrone_mav.settings import load_config  # noqa: E402
from twdrone_mav.tools.harness import run_sitl_closed_loop  # noqa: E402

REALISTIC = 'sitl.profile="realistic"'
ID_SEED = 100
SWEEPS = {
    "mass error": ("sitl.mass_scale", [0.8, 0.9, 1.0, 1.1, 1.2, 1.3], lambda v: f"{100 * (v - 1):+.0f} %"),
    "wind speed": ("sitl.wind", [0.0, 1.0, 2.0, 3.0], lambda v: f"{v:.0f} m/s"),
    "telemetry delay": ("sitl.telemetry_delay", [0.0, 0.02, 0.04, 0.06], lambda v: f"{1e3 * v:.0f} ms"),
    "position noise": ("sitl.position_noise", [0.0, 0.01, 0.02, 0.03], lambda v: f"{1e2 * v:.0f} cm"),
    "rolling resistance": ("sitl.rolling_resistance", [0.0, 0.01, 0.02, 0.03], lambda v: f"{v:.2f}"),
}


def override(key, value):
    if key == "sitl.wind":
        return f"sitl.wind=[0.0, {value}, 0.0]"
    return f"{key}={value}"


def identified_overrides(ident: dict, cfg) -> list[str]:
    """--set items for the planner's model from an identify result (refused values: the config's)."""
    k = [v if v is not None else cfg.attitude.k_eta[i] for i, v in enumerate(ident["k_eta"])]
    kd = [v if v is not None else cfg.attitude.k_eta_dot[i] for i, v in enumerate(ident["k_eta_dot"])]
    out = [f"attitude.k_eta=[{', '.join(f'{v:.6g}' for v in k)}]",
           f"attitude.k_eta_dot=[{', '.join(f'{v:.6g}' for v in kd)}]"]
    if ident["thrust_scale"] is not None:
        out.append(f"model.thrust_scale={ident['thrust_scale']:.6g}")
    if ident["delay_s"] is not None:
        out.append(f"model.delay_s={ident['delay_s']:.6g}")
    return out


def twdrone_sim(config, seed, sets, out):
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--config", str(config), "--seed", str(seed),
           "--out", str(out), "--quiet", "--no-plots"]
    for s in sets:
        cmd += ["--set", s]
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    return json.loads((Path(out) / "summary.json").read_text())


def identify(config, runs: Path, extra=()) -> tuple[list[str], dict]:
    log_dir = runs / "identify" / Path(config).stem
    twdrone_sim(config, ID_SEED, [REALISTIC, f"sitl.seed={ID_SEED}", *extra], log_dir)
    ident, cfg = identify_log(log_dir / "log.mcap")
    return identified_overrides(ident, cfg), ident


def fly(config, seed, sets, mavlink, out: Path) -> dict:
    sets = list(sets) + [f"sitl.seed={seed}"]
    t0 = time.time()
    if mavlink:
        run_dir = out / "mavlink" / f"{Path(config).stem}_{seed}"
        s = twdrone_sim(config, seed, sets, run_dir)
        truth = json.loads((run_dir / "sitl_truth.json").read_text())
        row = {"reached": s["reached_goal"], "collided": s["collided"],
               "final_distance": s["final_distance_m"], "max_altitude": s["max_altitude_m"],
               "flight_time": s["flight_time_s"],
               # the SITL's wall-clock setpoint timeout: a stalled machine, not the controller
               "failsafes": truth["counters"].get("failsafes", 0)}
    else:
        r = run_sitl_closed_loop(load_config(config, sets), seed=seed)
        row = {"reached": bool(r.reached_goal), "collided": r.collisions > 0,
               "final_distance": r.final_distance, "max_altitude": r.max_altitude,
               "flight_time": r.flight_time}
    row["success"] = row["reached"] and not row["collided"]
    row["wall_s"] = round(time.time() - t0, 1)
    return row


def run_table(rows, f, table, config, variant, value, sets, seeds, mavlink, out):
    for seed in seeds:
        for attempt in range(2):
            row = {"table": table, "config": str(config), "variant": variant, "value": value,
                   "seed": seed, "mavlink": mavlink, **fly(config, seed, sets, mavlink, out)}
            row = stamp(row, config, [*sets, f"sitl.seed={seed}"])
            # a lockstep run the SITL's wall-clock failsafe ended (the machine stalled for
            # sitl.setpoint_timeout) is kept in results.jsonl, marked, and flown once more
            retry = bool(row.get("failsafes")) and attempt == 0
            if retry:
                row["discarded"] = "wall-clock failsafe (machine stall); flown again"
            f.write(json.dumps(row) + "\n")
            f.flush()
            print(json.dumps(row), flush=True)
            if not retry:
                break
        rows.append(row)


def summarise(rows) -> str:
    """Markdown: one line per (table, config, variant, value): successes, collisions, misses."""
    groups = {}
    for r in rows:
        groups.setdefault((r["table"], r["config"], r["variant"], str(r["value"]), r["mavlink"]), []).append(r)
    lines, last = [], None
    for (table, config, variant, value, mavlink), rs in groups.items():
        if table != last:
            lines += ["", f"**{table}**", "",
                      "| config | model | value | success | collided | missed goal | final dist (median) | flew |",
                      "|---|---|---|---|---|---|---|---|"]
            last = table
        n = len(rs)
        ok = sum(r["success"] for r in rs)
        col = sum(r["collided"] for r in rs)
        miss = sum(not r["reached"] for r in rs)
        flew = sum(r["flight_time"] > 0 for r in rs)
        dist = sorted(r["final_distance"] for r in rs)[n // 2]
        lines.append(f"| {Path(config).stem} | {variant}{' (MAVLink)' if mavlink else ''} | {value} | "
                     f"{ok}/{n} | {col} | {miss} | {dist:.3f} m | {flew}/{n} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", nargs="*", default=None)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--mavlink", action="store_true", help="scenario tables over MAVLink lockstep")
    ap.add_argument("--no-sweeps", action="store_true")
    ap.add_argument("--no-nominal", action="store_true", help="skip the nominal-model comparison")
    ap.add_argument("--sweep-seeds", type=int, default=None, help="seeds per sweep point (default --seeds)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for every run (e.g. planner.threads=1)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "robustness"))
    ap.add_argument("--runs", default="/tmp/twdrone-robustness", help="where the sims write their logs")
    args = ap.parse_args(argv)
    library = sorted(glob.glob(str(REPO / "config" / "scenarios" / "*.toml")), key=lambda p: Path(p).stem != "paper")
    configs = args.configs or library or [str(REPO / "config" / "paper.toml")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = Path(args.runs)
    extra = list(args.sets)
    seeds = range(args.seeds)
    rows = []
    identified = {}
    with open(out / "results.jsonl", "w") as f:
        for config in configs:
            sets, ident = identify(config, runs, extra)
            identified[str(config)] = {"overrides": sets, "identify": ident}
            print(f"{config}: identified {sets} (refused: {list(ident['refused'])})", flush=True)
            run_table(rows, f, "scenarios (realistic)", config, "identified", "-",
                      [REALISTIC] + sets + extra, seeds, args.mavlink, runs)
            if not args.no_nominal:
                run_table(rows, f, "scenarios (realistic)", config, "nominal", "-", [REALISTIC] + extra,
                          seeds, args.mavlink, runs)
        (out / "identified.json").write_text(json.dumps(stamp(identified, configs, extra), indent=1))
        if not args.no_sweeps:
            config = configs[0]
            sets = identified[str(config)]["overrides"]
            for table, (key, values, label) in SWEEPS.items():
                for v in values:
                    run_table(rows, f, f"sweep: {table}", config, "identified", label(v),
                              [REALISTIC] + sets + extra + [override(key, v)],
                              range(args.sweep_seeds or args.seeds), False, runs)
    md = summarise(rows)
    header = (f"<!-- benchmarks/robustness.py {' '.join(argv if argv is not None else sys.argv[1:])}; "
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores; "
              f"{describe(provenance(configs, extra))} -->\n")
    (out / "tables.md").write_text(header + md)
    print(md)


if __name__ == "__main__":
    main()
