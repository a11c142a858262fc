"""`twdrone bench`: planning-step timing over a grid of K and T, with the NumPy baseline.

Each grid point builds a Planner (k_aux = K / 5 as in the paper) and is warmed up (compiled, and
WARMUP_STEPS untimed steps) before any timing. The timed steps then run round-robin over the grid
points, one step of each in turn, on two states of a closed-loop run of the paper scenario (on
the ground by the first post, in flight over the lying cylinder), so a slow phase of a shared machine
falls on every row alike instead of on whichever ran then. Each row reports min / p50 / p99 and
the spread (p90 / p10); a row whose cost per sample-step is more than OUTLIER_RATIO times the
grid's median is flagged (`outlier`: on an honest machine the cost per sample-step falls or
stays level as K and T grow). The naive NumPy implementation of the same step (mppi_reference)
is timed at K = 1500, T = 100 in the same run, as the ratio baseline.
"""
from __future__ import annotations

import json
import os
import platform
import time

import numpy as np

from ..evidence.stats import percentiles
from ..planner.planner import Planner
from ..planner.oracle import reference_step
from ..settings import load_config

GRID_K = (500, 1500, 6000, 10000)   # 10,000: issue 11's large-K target
GRID_T = (50, 100)
STATES = (
    # states of a closed-loop run of the paper scenario (the harness, defaults, seed 0):
    # on the ground at 1.5 s, driving round the first post (the guide's way)
    (np.array([0.29, 0.38, 0.0, 0.72, 0.02, 0.0, 0.36, 0.31, 0.0, -0.63, 0.12, 0.0]), 1.5),
    # in flight over the lying cylinder at 4.6 s
    (np.array([1.75, 0.53, 0.52, 0.0, 0.09, -0.06, 0.56, -0.04, 0.5, 0.0, 0.54, -0.13]), 4.6),
)
# (Before issue 11 the ground state lay inside the first post's inflated cylinder: every sample
# collided, the weights were nearly one-hot and the update cost almost nothing, which no real
# cycle sees.)


def grid_config(K, T, threads=0, precision="float64"):
    return load_config(None, [f"planner.K={K}", f"planner.k_aux={K // 5}", f"planner.horizon={T}",
                              f"planner.threads={threads}", f'planner.precision="{precision}"'])


WARMUP_STEPS = 5
OUTLIER_RATIO = 1.5


def time_grid(points, repeats, threads=0, precision="float64"):
    """Round-robin timing of planners at the grid points [(K, T)]: one row each."""
    planners = []
    for K, T in points:
        p = Planner(grid_config(K, T, threads, precision))
        p.warmup()
        for i in range(WARMUP_STEPS):
            x, t = STATES[i % len(STATES)]
            p.plan(x, t, i)
        planners.append(p)
    times = [[] for _ in points]
    for i in range(repeats):
        x, t = STATES[i % len(STATES)]
        for n, p in enumerate(planners):
            t0 = time.perf_counter()
            p.plan(x, t, WARMUP_STEPS + i)
            times[n].append(time.perf_counter() - t0)
    rows = [{**_row("numba", K, T, ts), "threads": p.threads, "precision": precision}
            for (K, T), ts, p in zip(points, times, planners)]
    flag_outliers(rows)
    return rows


def flag_outliers(rows):
    """Mark rows whose ns per sample-step is out of line with the rest of the grid."""
    typical = float(np.median([r["ns_per_sample_step"] for r in rows]))
    for r in rows:
        r["outlier"] = bool(r["ns_per_sample_step"] > OUTLIER_RATIO * typical)


def time_reference(K, T, repeats):
    planner = Planner(grid_config(K, T))
    times = []
    for i in range(repeats):
        x, t = STATES[i % len(STATES)]
        t0 = time.perf_counter()
        reference_step(planner, x, t, i)
        times.append(time.perf_counter() - t0)
    return _row("numpy", K, T, times)


def _row(impl, K, T, times):
    ms = 1e3 * np.asarray(times)
    p = percentiles(ms, (10, 50, 90, 99))
    return {"impl": impl, "K": K, "T": T, "min_ms": round(float(ms.min()), 3),
            "p50_ms": round(p["p50"], 3), "p99_ms": round(p["p99"], 3),
            "spread": round(p["p90"] / p["p10"], 3),
            "ns_per_sample_step": round(p["p50"] * 1e6 / (K * T), 2), "repeats": len(times)}


def sensed_planners(K, T, threads=0, precision="float64"):
    """(name, planner) at K, T: without a map; with the default sensed map (12 x 12 x 3 m at
    0.1 m) holding a wall with a gap across the paper scenario's path and a post field; and
    with that map and two tracked movers crossing the path (issue 32: the map's cost). The
    sensed ones drive where the camera looks and slow down in unseen space (seen up to 3 m
    ahead), as a sensed run does (sensing.reverse_weight, unknown_*)."""
    from ..model.occupancy import OccupancyConfig, OccupancyMap
    cfg = grid_config(K, T, threads, precision)
    m = OccupancyMap(OccupancyConfig(), 0.4, center=(0.0, 0.0, 0.0))
    ij = lambda x, y: tuple(np.floor((np.array([x, y]) - m.origin[:2]) / m.resolution).astype(int))  # noqa: E731
    (i0, j0), (i1, j1) = ij(2.5, -3.0), ij(2.7, 0.2)
    m.blocked[i0:i1, j0:j1, :] = 1
    (i0, j0), (i1, j1) = ij(2.5, 0.8), ij(2.7, 3.0)
    m.blocked[i0:i1, j0:j1, :] = 1
    for x, y in ((1.0, 1.0), (1.2, -0.6), (3.5, 0.4), (4.0, -1.0)):
        (i0, j0), (i1, j1) = ij(x - 0.4, y - 0.4), ij(x + 0.4, y + 0.4)
        m.blocked[i0:i1, j0:j1, :] = 1
    m.known[:ij(3.0, 0.0)[0]] = 1   # seen up to 3 m ahead, unknown beyond (sensing.unknown_*)
    m.refresh_flags()
    out = []
    for name in ("no map", "map", "map + 2 movers"):
        p = Planner(cfg)
        if name != "no map":
            p.set_map(m.flags, m.origin, m.resolution)
            p.set_forward(cfg.sensing.reverse_weight)
            p.set_unknown(cfg.sensing.unknown_weight, cfg.sensing.unknown_speed)
        if name.endswith("movers"):
            p.set_movers([(1.5, 2.0, 0.0, -1.2, 0.6), (2.0, -2.0, 0.0, 1.0, 0.6)])
        out.append((name, p))
    return out


def time_sensed(K, T, repeats, threads=0, precision="float64"):
    """Round-robin timing of sensed_planners: one row each, with its ratio to "no map"."""
    named = sensed_planners(K, T, threads, precision)
    for _, p in named:
        p.warmup()
        for i in range(WARMUP_STEPS):
            x, t = STATES[i % len(STATES)]
            p.plan(x, t, i)
    times = [[] for _ in named]
    for i in range(repeats):
        x, t = STATES[i % len(STATES)]
        for n, (_, p) in enumerate(named):
            t0 = time.perf_counter()
            p.plan(x, t, WARMUP_STEPS + i)
            times[n].append(time.perf_counter() - t0)
    rows = [{**_row("numba", K, T, ts), "sensing": name, "threads": p.threads}
            for (name, p), ts in zip(named, times)]
    for r in rows:
        r["vs_no_map"] = round(r["p50_ms"] / rows[0]["p50_ms"], 3)
    return rows


def main_sensed(args) -> int:
    rows = time_sensed(1500, 100, args.repeats, args.threads, args.precision)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"planning step with the sensed map, K=1500 T=100, {rows[0]['threads']} numba threads, "
          f"{os.cpu_count()} cpus, {platform.machine()}, {time.strftime('%Y-%m-%d %H:%M')}")
    for r in rows:
        print(f"{r['sensing']:<16} p50 {r['p50_ms']:8.3f} ms  p99 {r['p99_ms']:8.3f} ms  "
              f"x{r['vs_no_map']:.2f} of no map (medians)")
    return 0


def run_bench(repeats=30, quick=False, threads=0, precision="float64"):
    grid_k = (500, 1500) if quick else GRID_K
    grid_t = (50,) if quick else GRID_T
    rows = time_grid([(K, T) for K in grid_k for T in grid_t], repeats, threads, precision)
    base_k, base_t = (500, 50) if quick else (1500, 100)
    rows.append(time_reference(base_k, base_t, max(3, repeats // 6)))
    return rows


def main_bench(args) -> int:
    if getattr(args, "sensing", False):
        return main_sensed(args)
    rows = run_bench(args.repeats, args.quick, args.threads, args.precision)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"planning step, {rows[0]['precision']} lanes, {rows[0]['threads']} numba threads, "
          f"{os.cpu_count()} cpus, "
          f"{platform.machine()}, {time.strftime('%Y-%m-%d %H:%M')}")
    print(f"{'impl':<6} {'K':>5} {'T':>4} {'min ms':>8} {'p50 ms':>8} {'p99 ms':>8} {'spread':>7} "
          f"{'ns/sample-step':>15}")
    for r in rows:
        flag = "  <- out of line with the grid" if r.get("outlier") else ""
        print(f"{r['impl']:<6} {r['K']:>5} {r['T']:>4} {r['min_ms']:>8.3f} {r['p50_ms']:>8.3f} "
              f"{r['p99_ms']:>8.3f} {r['spread']:>7.2f} {r['ns_per_sample_step']:>15.2f}{flag}")
    base = rows[-1]
    fast = next((r for r in rows if r["impl"] == "numba" and r["K"] == base["K"] and r["T"] == base["T"]), None)
    if fast:
        print(f"numba / numpy speed-up at K={base['K']}, T={base['T']}: "
              f"{base['p50_ms'] / fast['p50_ms']:.1f}x (medians)")
    return 0
