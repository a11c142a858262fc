"""Render benchmarks/results/*.json as the README's markdown tables.

    python benchmarks/render_results.py            # prints the tables

Inputs: bench.json (`twdrone bench --json`), inprocess_*.json (benchmarks/inprocess_sweeps.sh),
sim_*.json (benchmarks/sim_sweep.py --json), log_jitter.json (benchmarks/log_jitter.py --json).
"""
import json
import statistics
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

INPROCESS = [
    ("default", "defaults (`config/paper.toml`)"),
    ("no_aux", "`planner.k_aux=0` (the paper's ablation)"),
    ("instant_model", "`planner.attitude_model=\"instant\"` (the paper's F)"),
    ("no_margin", "`planner.obstacle_margin=0` (the paper's inflation only)"),
    ("paper_gains_second_order", "the paper's attitude gains 20/10, second-order F"),
    ("paper_literal", "`config/paper_literal.toml` (gains 20/10, instant F, no margin)"),
    ("paper_literal_no_aux", "`config/paper_literal.toml`, `k_aux=0`"),
]


def load(name):
    path = RESULTS / name
    return json.loads(path.read_text()) if path.exists() else None


def inprocess_table():
    lines = ["| variant | success | reached goal | collided | flew over the lying cylinder | final distance (median) |",
             "|---|---|---|---|---|---|"]
    for key, label in INPROCESS:
        d = load(f"inprocess_{key}.json")
        if not d:
            continue
        runs = d["runs"]
        n = len(runs)
        med = statistics.median(r["final_distance_m"] for r in runs)
        lines.append(f"| {label} | {d['successes']}/{n} | {d['reached']}/{n} | {d['collided']}/{n} | "
                     f"{sum(r['flew_over'] for r in runs)}/{n} | {med:.3f} m |")
    return "\n".join(lines)


def bench_table():
    rows = load("bench.json")
    if not rows:
        return ""
    lines = ["| impl | K | T | p50 ms | p99 ms | ns / sample-step |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['impl']} | {r['K']} | {r['T']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
                     f"{r['ns_per_sample_step']:.1f} |")
    base = rows[-1]
    fast = next(r for r in rows if r["impl"] == "numba" and r["K"] == base["K"] and r["T"] == base["T"])
    lines.append("")
    lines.append(f"numba / NumPy speed-up at K = {base['K']}, T = {base['T']}: "
                 f"{base['p50_ms'] / fast['p50_ms']:.0f}x (medians, {fast.get('threads', '?')} threads).")
    one = load("bench_threads1.json")
    if one:
        r = next(r for r in one if r["impl"] == "numba" and r["K"] == 1500 and r["T"] == 100)
        lines.append(f"With one numba thread (`twdrone bench --threads 1`): K = 1500, T = 100 p50 "
                     f"{r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms.")
    return "\n".join(lines)


def sim_tables():
    out = []
    for path in sorted(RESULTS.glob("sim_*.json")):
        d = json.loads(path.read_text())
        out.append(f"`{path.name}`:\n")
        out.append(render_sim(d))
    return "\n".join(out)


def render_sim(d):
    variants = d["variants"] if isinstance(d, dict) and "variants" in d else d
    realtime = isinstance(d, dict) and d.get("realtime")
    head = "| variant | success | reached goal | collided | flew over | final distance (median) | plan ms p50 | overruns |"
    lines = [head + (" loop jitter p99 ms (median) | compensated latency ms (median) |" if realtime else ""),
             "|---|---|---|---|---|---|---|---|" + ("---|---|" if realtime else "")]
    for v in variants:
        rows = v["rows"]
        n = len(rows)
        succ = sum(r["reached_goal"] and not r["collided"] for r in rows)
        reached = sum(r["reached_goal"] for r in rows)
        coll = sum(bool(r["collided"]) for r in rows)
        flew = sum((r.get("max_altitude_m") or 0) > 0.414 for r in rows)
        med = statistics.median(r["final_distance_m"] for r in rows)
        plan = statistics.median(r["plan_ms_p50"] for r in rows)
        over = sum(r.get("overruns", 0) for r in rows)
        cyc = sum(r.get("cycles", 0) for r in rows)
        line = (f"| {v['variant']} | {succ}/{n} | {reached}/{n} | {coll}/{n} | {flew}/{n} | {med:.3f} m | "
                f"{plan:.2f} | {over}/{cyc} ({100.0 * over / max(cyc, 1):.2f} %) |")
        if realtime:
            jit = [r["jitter_ms_p99"] for r in rows if "jitter_ms_p99" in r]
            lat = [r["latency_ms_p50"] for r in rows if "latency_ms_p50" in r]
            line += (f" {statistics.median(jit):.2f} |" if jit else " - |")
            line += (f" {statistics.median(lat):.1f} |" if lat else " - |")
        lines.append(line)
    return "\n".join(lines)


def log_size_line():
    """MB of log per minute of flight, from the lockstep MAVLink sweep's runs."""
    d = load("sim_lockstep.json")
    if not d:
        return ""
    rates = []
    for v in d["variants"]:
        for r in v["rows"]:
            size, dur = r.get("log_bytes"), r.get("duration_s")
            if size is None and "out" in r:
                p = Path(r["out"]) / "summary.json"
                if p.exists():
                    s = json.loads(p.read_text())
                    size, dur = s["log"]["bytes"], s["duration_s"]
            if size and dur:
                rates.append((v["variant"], size / 1e6 / (dur / 60.0)))
    out = []
    for name in dict.fromkeys(n for n, _ in rates):
        vals = [x for n, x in rates if n == name]
        out.append(f"{name}: {statistics.median(vals):.1f} MB per minute (median of {len(vals)} runs, "
                   f"{min(vals):.1f}-{max(vals):.1f})")
    return "Log size (zstd chunks, raw MAVLink included): " + "; ".join(out) + "."


def jitter_table():
    rows = load("log_jitter.json")
    if not rows:
        return ""
    lines = ["| run | cycles | jitter p50 / p99 / max (ms) | deadline misses | log call p50 / p99 (us) | dropped |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['cycles']} | {r['jitter_p50_ms']:.2f} / {r['jitter_p99_ms']:.2f} / "
                     f"{r['jitter_max_ms']:.2f} | {r['deadline_misses']} | {r['log_call_p50_us']:.1f} / "
                     f"{r['log_call_p99_us']:.1f} | {r['dropped']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    for title, body in (("In process", inprocess_table()), ("Over MAVLink", sim_tables()),
                        ("Planner timing", bench_table()), ("Logging", jitter_table()),
                        ("Log size", log_size_line())):
        if body:
            print(f"### {title}\n\n{body}\n")
