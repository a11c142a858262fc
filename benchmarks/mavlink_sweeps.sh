#!/usr/bin/env bash
# The MAVLink tables of docs/results.md: the paper scenario as `twdrone sim` (the SITL as a child process,
# the companion loop over MAVLink on loopback), 10 seeds per variant, lockstep and real time
# (twdrone sweep --mavlink; rows in benchmarks/results/sweep_mavlink_*/). Real time needs an
# otherwise idle machine, and one run at a time, to mean anything.
set -euo pipefail
cd "$(dirname "$0")/.."
TW=${TW:-".venv/bin/python -m twdrone_mav.cli"}
SEEDS=${SEEDS:-0-9}
WORKERS=${WORKERS:-2}
$TW sweep --mavlink --config config/scenarios/paper.toml --seeds "$SEEDS" --workers "$WORKERS" \
    --variant attitude: --variant 'torque:link.output="torque"' --variant 'no-aux:planner.k_aux=0' \
    --out benchmarks/results/sweep_mavlink_lockstep
$TW sweep --mavlink --realtime --config config/scenarios/paper.toml --seeds "$SEEDS" --workers 1 \
    --variant attitude: --variant 'torque:link.output="torque"' \
    --variant 'attitude-no-latency-comp:link.latency_compensation=false' \
    --out benchmarks/results/sweep_mavlink_realtime
