#!/bin/bash
# Issue 32's "real time on the defaults holds as today", with sensing on: `twdrone sim --realtime`
# (wall clock, anytime planning, over MAVLink) on the paper scenario told nothing, seeing with
# the SITL's ring and camera, 15 s, seeds 0-4, one run at a time; and the same runs with sensing
# off and the scenario told, the baseline. Rows (overruns, samples_used, plan ms, sensing figures,
# success) in OUT/results.jsonl, the table in OUT/results.md, the run's provenance beside them.
# Run it on a quiet machine: its figures are the machine's. ONECORE=1: the whole run pinned to
# core 0 with a busy loop pinned there beside it (a slow, shared companion; default OUT then
# benchmarks/results/realtime_sensing_onecore). SENSED_SET: more settings of the sensed
# variant, e.g. ',sensing.unseen_lift_cost=2' (its leading comma included).
#   [ONECORE=1] [SENSED_SET=,...] bash benchmarks/realtime_sensing.sh [OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
if [ "${ONECORE:-0}" = 1 ]; then
    OUT=${1:-benchmarks/results/realtime_sensing_onecore}
    taskset -cp 0 $$ > /dev/null   # this shell, so everything it starts from here (provenance too)
    "$PY" -c 'while True: pass' &
    BUSY=$!
    trap 'kill $BUSY' EXIT
else
    OUT=${1:-benchmarks/results/realtime_sensing}
fi
rm -rf "$OUT"   # a sweep resumes its folder: this table is made whole, at one commit
sweep "$OUT" --mavlink --realtime --seeds 0-4 --workers 1 --set scenario.duration=15 \
    --variant "sensed:sensing.enabled=true,sitl.hide_scenario_obstacles=true,sitl.range_ring.enabled=true,sitl.depth_camera.enabled=true${SENSED_SET:-}" \
    --variant 'told:sensing.enabled=false'
