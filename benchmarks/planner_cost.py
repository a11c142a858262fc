"""What the planner's new parts cost: one planning step (K = 1500, T = 100) of this checkout, of
its parts switched off one by one, and of an older commit, timed in alternating subprocesses.

    python benchmarks/planner_cost.py --base 4a17dd1 [--rounds 5] [--repeats 60] [--threads N]
                                      [--json FILE]

The older commit is checked out once into a temporary git worktree. Each round runs every variant
once, in turn, in a fresh process (compile caches warm, one untimed warm-up step), so slow
phases of a shared machine hit every variant alike; the table gives the median over all steps
of all rounds and the ratio to this checkout's defaults. Every variant, the older commit
included, plans on this checkout's states (twdrone_mav.tools.bench.STATES).
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from provenance import provenance, utc_now  # noqa: E402
VARIANTS = {
    "defaults": [],
    "temperature fixed (no ESS search)": ['planner.temperature="fixed"'],
    "no smoothing": ["planner.smoothing_window=0"],
    "white noise": ["planner.noise_corr=0.0"],
    "no guide (straight reference)": ["planner.guide=false"],
}
SNIPPET = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from twdrone_mav.settings import load_config
from twdrone_mav.planner.planner import Planner
overrides = json.loads(sys.argv[2])
repeats = int(sys.argv[3])
STATES = [(np.array(x), t) for x, t in json.loads(sys.argv[4])]
p = Planner(load_config(None, ["planner.K=1500", "planner.k_aux=300", "planner.horizon=100",
                               *overrides]))
p.warmup()
times = []
for i in range(repeats):
    x, t = STATES[i % len(STATES)]
    t0 = time.perf_counter()
    p.plan(x, t, i)
    times.append(time.perf_counter() - t0)
print(json.dumps(times))
"""


def run(repo, overrides, repeats):
    from twdrone_mav.tools.bench import STATES
    states = json.dumps([(list(map(float, x)), t) for x, t in STATES])
    out = subprocess.run([sys.executable, "-c", SNIPPET, str(repo), json.dumps(overrides),
                          str(repeats), states], capture_output=True, text=True, check=True,
                         cwd=repo)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default=None, help="an older commit to compare with")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--threads", type=int, default=0, help="planner.threads (0: every core)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    threads = [f"planner.threads={args.threads}"]
    jobs = {name: (REPO, [*threads, *ov]) for name, ov in VARIANTS.items()}
    # each variant's provenance as the rounds start (the code they run), dated when written
    base = ["planner.K=1500", "planner.k_aux=300", "planner.horizon=100"]   # the SNIPPET's
    given = {name: provenance(None, [*base, *ov]) for name, (_, ov) in jobs.items()}
    tmp = None
    if args.base:
        tmp = tempfile.mkdtemp(prefix="twdrone_base_")
        subprocess.run(["git", "worktree", "add", "--detach", tmp, args.base], cwd=REPO, check=True,
                       capture_output=True)
        jobs[f"commit {args.base}"] = (Path(tmp), threads)
        given[f"commit {args.base}"] = provenance(repo=tmp)   # that checkout's commit
    times = {name: [] for name in jobs}
    try:
        for r in range(args.rounds):
            for name, (repo, ov) in jobs.items():
                times[name] += run(repo, ov, args.repeats)
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    finally:
        if tmp:
            subprocess.run(["git", "worktree", "remove", "--force", tmp], cwd=REPO,
                           capture_output=True)
    ref = float(np.median(times["defaults"]))
    rows = [{"variant": n, "p50_ms": round(1e3 * float(np.median(t)), 3),
             "p99_ms": round(1e3 * float(np.percentile(t, 99)), 3),
             "ratio_to_defaults": round(float(np.median(t)) / ref, 3), "steps": len(t),
             "provenance": {**given[n], "date": utc_now()}}
            for n, t in times.items()]
    print("| variant | p50 ms | p99 ms | vs defaults |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | {r['ratio_to_defaults']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"rounds": args.rounds, "repeats": args.repeats,
                                               "threads": args.threads, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
