#!/usr/bin/env bash
# The MAVLink tables of docs/results.md: the paper scenario as `twdrone sim` (the SITL as a child process,
# the companion loop over MAVLink on loopback), 10 seeds per variant, lockstep and real time
# (twdrone sweep --mavlink; rows in benchmarks/results/sweep_mavlink_*/, each run's provenance in
# provenance.json beside them). Real time needs an otherwise idle machine, and one run at a time,
# to mean anything.
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
SEEDS=${SEEDS:-0-9}
WORKERS=${WORKERS:-2}
sweep benchmarks/results/sweep_mavlink_lockstep --mavlink --config config/scenarios/paper.toml \
    --seeds "$SEEDS" --workers "$WORKERS" \
    --variant attitude: --variant 'torque:link.output="torque"' --variant 'no-aux:planner.k_aux=0'
sweep benchmarks/results/sweep_mavlink_realtime --mavlink --realtime --config config/scenarios/paper.toml \
    --seeds "$SEEDS" --workers 1 \
    --variant attitude: --variant 'torque:link.output="torque"' \
    --variant 'attitude-no-latency-comp:link.latency_compensation=false'
