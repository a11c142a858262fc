"""`twdrone bench` run several times, in fresh processes, per lane precision and thread count:
the spread between runs on a shared machine is larger than within one, so docs/results.md quotes the
median of the runs' p50s (and their range).

    python benchmarks/bench_repeat.py [--runs 5] [--threads 0 1] [--precision float64 float32]
                                      [--json FILE]
"""
import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from provenance import provenance
from report import print_table, write_json

REPO = Path(__file__).resolve().parent.parent
POINTS = ((1500, 100), (10000, 100))   # issue 11's targets


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--precision", nargs="+", default=["float64", "float32"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    runs = []
    for n in range(args.runs):   # the configurations interleaved, run by run
        for threads in args.threads:
            for precision in args.precision:
                out = subprocess.run([sys.executable, "-m", "twdrone_mav.cli", "bench", "--json",
                                      "--threads", str(threads), "--precision", precision],
                                     cwd=REPO, capture_output=True, text=True, check=True).stdout
                runs.append({"run": n, "threads": threads, "precision": precision,
                             "rows": json.loads(out),
                             "provenance": provenance(None, [f"planner.threads={threads}",
                                                             f'planner.precision="{precision}"'])})
                print(f"run {n + 1}/{args.runs}: threads {threads}, {precision}", file=sys.stderr)
    table = []
    for threads in args.threads:
        for precision in args.precision:
            mine = [run for run in runs if run["threads"] == threads and run["precision"] == precision]
            used = next(r["threads"] for r in mine[0]["rows"] if r["impl"] == "numba")
            for K, T in POINTS:
                p50 = [r["p50_ms"] for run in mine for r in run["rows"]
                       if r["impl"] == "numba" and r["K"] == K and r["T"] == T]
                table.append((precision, used, K, T, f"{statistics.median(p50):.2f}",
                              f"{min(p50):.2f} - {max(p50):.2f}", len(p50)))
    print_table(["precision", "threads", "K", "T", "p50 ms: median of the runs",
                 "min - max of the runs", "runs"], table)
    write_json(args.json, {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "runs": runs})

if __name__ == "__main__":
    main()
