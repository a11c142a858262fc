"""Render benchmarks/results/*.json as the README's markdown tables that `twdrone sweep` does not
write itself (each sweep's own table is OUT/results.md).

    python benchmarks/render_results.py            # prints the tables

Inputs: bench.json (`twdrone bench --json`), bench_threads1.json (`--threads 1`),
log_jitter.json (benchmarks/log_jitter.py --json), and the log sizes of the MAVLink lockstep
sweep's rows (sweep_mavlink_lockstep/results.jsonl, benchmarks/mavlink_sweeps.sh).
"""
import json
import statistics
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def load(name):
    path = RESULTS / name
    return json.loads(path.read_text()) if path.exists() else None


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


def log_size_line():
    """MB of log per minute of flight, from the lockstep MAVLink sweep's rows."""
    path = RESULTS / "sweep_mavlink_lockstep" / "results.jsonl"
    if not path.exists():
        return ""
    rates: dict = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        if r.get("log_bytes") and r.get("duration_s"):
            rates.setdefault(r["variant"], []).append(r["log_bytes"] / 1e6 / (r["duration_s"] / 60.0))
    out = [f"{name}: {statistics.median(v):.1f} MB per minute (median of {len(v)} runs, "
           f"{min(v):.1f}-{max(v):.1f})" for name, v in rates.items()]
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
    for title, body in (("Planner timing", bench_table()), ("Logging", jitter_table()),
                        ("Log size", log_size_line())):
        if body:
            print(f"### {title}\n\n{body}\n")
