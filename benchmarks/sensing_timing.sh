#!/usr/bin/env bash
# Issue 32's timing targets, on a quiet machine: the planning step with the sensed map against
# without it (`twdrone bench --sensing`: K = 1500, T = 100, no map / the default map with a wall
# and posts / the map and two movers; three runs each on 1 and on 2 numba threads) and the map's
# update per depth frame (benchmarks/occupancy_bench.py: 160 x 120 rays, and the default camera's
# 32 x 24; the default map).
# Rows in benchmarks/results/sensing_timing/, the run's provenance beside them.
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
OUT=benchmarks/results/sensing_timing
mkdir -p "$OUT"
"$PY" benchmarks/provenance.py --out "$OUT/provenance.json" -- bench --sensing --repeats 60
for threads in 1 2; do
    for run in 1 2 3; do
        $TW bench --sensing --repeats 60 --json --threads "$threads" > "$OUT/bench_threads${threads}_run${run}.json"
    done
done
"$PY" benchmarks/occupancy_bench.py --frames 150 --passes 5 --json > "$OUT/occupancy.json"
# the SITL's and the companion's default camera, 32 x 24 rays (the row above: 160 x 120)
"$PY" benchmarks/occupancy_bench.py --frames 150 --passes 5 --rays 32x24 --json > "$OUT/occupancy_default_camera.json"
