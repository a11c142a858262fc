"""The online disturbance estimate (issue 23) measured: estimate on and off (docs/results.md).

1. paper: the paper scenario over MAVLink in lockstep (`twdrone sweep --mavlink`), realistic
   profile, the variants below each with disturbance.enabled = true and false:
   rolling resistance 0.01 / 0.03 / 0.06 / 0.1 / 0.2, a steady wind across the course
   (sitl.wind = [0, v, 0]) of 0 / 1 / 2 / 3 m/s, a payload of +20 % (sitl.mass_scale = 1.2);
2. library (--library): every scenario of config/scenarios in process, estimate on and off,
   on the ideal plant (tools.harness.run_closed_loop: no regression) and under the realistic
   profile at rolling resistance 0.06 (run_sitl_closed_loop).

    python benchmarks/disturbance.py [--seeds 0-9] [--workers 2] [--only rr,wind,payload]
                                     [--library] [--out benchmarks/results/disturbance]

Writes OUT/paper/results.jsonl (the sweep's rows; each run's provenance in OUT/paper/provenance.json),
OUT/library.jsonl (each row with its provenance) and OUT/tables.md: per
variant success (within 0.1 m of the goal, below 0.05 m/s, no collision), final distance
(median and max), energy vs hover, roughness (RMS d theta, RMS d f). Resumable (the sweep's rows).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from provenance import append_run, stamp  # noqa: E402

from twdrone_mav.settings import load_config  # noqa: E402
from twdrone_mav.tools.harness import run_closed_loop, run_sitl_closed_loop  # noqa: E402
from twdrone_mav.tools.sweep import parse_seeds  # noqa: E402

REALISTIC = 'sitl.profile="realistic"'
GROUPS = {
    "rr": [(f"rr {v}", [f"sitl.rolling_resistance={v}"]) for v in (0.01, 0.03, 0.06, 0.1, 0.2)],
    "wind": [(f"wind {v} m/s", [f"sitl.wind=[0.0, {v}, 0.0]"]) for v in (0.0, 1.0, 2.0, 3.0)],
    "payload": [("payload +20 %", ["sitl.mass_scale=1.2"])],
}


def variant_args(only) -> list[str]:
    out = []
    for group in only:
        for name, overrides in GROUPS[group]:
            for on in ("on", "off"):
                items = [*overrides, f"disturbance.enabled={'true' if on == 'on' else 'false'}"]
                out += ["--variant", f"{name} est {on}:" + ",".join(items)]
    return out


def run_paper(args, out: Path):
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sweep", "--mavlink",
           "--config", str(REPO / "config/scenarios/paper.toml"), "--seeds", args.seeds,
           "--set", REALISTIC, "--workers", str(args.workers), "--out", str(out / "paper"),
           *variant_args(args.only.split(","))]
    if not args.table_only:   # the sweep writes the rows: its provenance beside them
        append_run(out / "paper" / "provenance.json", " ".join(cmd[1:]), out / "paper" / "results.jsonl",
                   REPO / "config/scenarios/paper.toml", [REALISTIC])
        subprocess.run(cmd, check=True)
    rows = [json.loads(line) for line in (out / "paper" / "results.jsonl").read_text().splitlines()
            if line.strip()]
    wanted = {f"{n} est {o}" for g in args.only.split(",") for n, _ in GROUPS[g] for o in ("on", "off")}
    seeds = set(parse_seeds(args.seeds))
    return [r for r in rows if r["variant"] in wanted and r["seed"] in seeds]


def run_library(args, out: Path) -> list[dict]:
    path = out / "library.jsonl"
    done = ({(r["scenario"], r["plant"], r["estimate"], r["seed"])
             for r in map(json.loads, path.read_text().splitlines())} if path.exists() else set())
    with path.open("a") as f:
        for config in sorted((REPO / "config/scenarios").glob("*.toml")):
            for plant, extra, fly in (("ideal", [], run_closed_loop),
                                      ("realistic rr 0.06", [REALISTIC, "sitl.rolling_resistance=0.06"],
                                       run_sitl_closed_loop)):
                for on in ("on", "off"):
                    for seed in parse_seeds(args.seeds):
                        key = (config.stem, plant, on, seed)
                        if key in done or args.table_only:
                            continue
                        cfg = load_config(str(config), [*extra, f"disturbance.enabled={on == 'on'}".lower(),
                                                        f"planner.seed={seed}"])
                        t0 = time.perf_counter()
                        r = fly(cfg, seed=seed)
                        row = {"scenario": config.stem, "plant": plant, "estimate": on, "seed": seed,
                               "reached_goal": r.reached_goal, "collided": r.collisions > 0,
                               "final_distance_m": r.final_distance, "flight_time_s": r.flight_time,
                               "energy_vs_hover": r.quality["energy_vs_hover"],
                               "roughness": r.quality["roughness"],
                               "wall_s": round(time.perf_counter() - t0, 1)}
                        f.write(json.dumps(stamp(row, cfg)) + "\n")
                        f.flush()
                        print(f"{config.stem} {plant} est {on} seed {seed}: reached "
                              f"{row['reached_goal']}, {row['final_distance_m']:.3f} m", flush=True)
    return [json.loads(line) for line in path.read_text().splitlines()]


def summarise(rows) -> dict:
    ok = [bool(r.get("reached_goal")) and not r.get("collided") for r in rows]
    dist = [r["final_distance_m"] for r in rows if r.get("final_distance_m") is not None]
    energy = [r["energy_vs_hover"] for r in rows if "energy_vs_hover" in r]
    dth = [r["roughness"]["rms_dtheta_rad"] for r in rows if "roughness" in r]
    df = [r["roughness"]["rms_df_N"] for r in rows if "roughness" in r]
    med = (lambda v: float(np.median(v)) if v else float("nan"))
    return {"n": len(rows), "success": sum(ok), "dist_p50": med(dist),
            "dist_max": max(dist) if dist else float("nan"), "energy": med(energy),
            "dtheta": med(dth), "df": med(df)}


def table(groups: dict, label: str) -> str:
    lines = [f"| {label} | estimate | success | final distance p50 / max (m) | energy vs hover | "
             "RMS d theta (rad) | RMS d f (N) |", "|---|---|---|---|---|---|---|"]
    for (name, on), rows in groups.items():
        s = summarise(rows)
        lines.append(f"| {name} | {on} | {s['success']}/{s['n']} | {s['dist_p50']:.3f} / "
                     f"{s['dist_max']:.3f} | {s['energy']:.3f} | {s['dtheta']:.4f} | {s['df']:.3f} |")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", default="rr,wind,payload", help="the paper's groups: rr, wind, payload")
    p.add_argument("--no-paper", action="store_true", help="skip the MAVLink paper table")
    p.add_argument("--library", action="store_true", help="also the library in process")
    p.add_argument("--table-only", action="store_true",
                   help="no runs: tabulate the paper rows already in OUT (a subset of seeds or groups)")
    p.add_argument("--out", default=str(REPO / "benchmarks/results/disturbance"))
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"Seeds {args.seeds}; realistic profile unless said; success: within 0.1 m of the "
             "goal, below 0.05 m/s, no collision.\n"]
    if not args.no_paper:
        groups: dict = {}
        for r in run_paper(args, out):
            name, _, on = r["variant"].rpartition(" est ")
            groups.setdefault((name, on), []).append(r)
        order = [(n, o) for g in args.only.split(",") for n, _ in GROUPS[g] for o in ("on", "off")]
        parts.append("## Paper scenario, MAVLink lockstep\n\n"
                     + table({k: groups[k] for k in order if k in groups}, "variant"))
    if args.library:
        groups = {}
        for r in run_library(args, out):
            groups.setdefault((f"{r['scenario']} ({r['plant']})", r["estimate"]), []).append(r)
        parts.append("## Library, in process\n\n" + table(dict(sorted(groups.items())), "scenario"))
    (out / "tables.md").write_text("\n\n".join(parts) + "\n")
    print("\n\n".join(parts))


if __name__ == "__main__":
    main()
