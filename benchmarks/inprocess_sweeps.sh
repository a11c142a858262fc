#!/usr/bin/env bash
# The deviation table of docs/results.md: the paper scenario in process with the paper's choices put back
# one at a time, 10 seeds each (twdrone sweep; rows in benchmarks/results/sweep_deviations/ and,
# for config/paper_literal.toml, sweep_deviations_literal/; each run's provenance in
# provenance.json beside them).
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
SEEDS=${SEEDS:-0-9}
WORKERS=${WORKERS:-2}
OUT=${OUT:-benchmarks/results/sweep_deviations}
sweep "$OUT" --config config/scenarios/paper.toml --seeds "$SEEDS" --workers "$WORKERS" \
    --variant defaults: \
    --variant 'k_aux=0:planner.k_aux=0' \
    --variant 'instant-F:planner.attitude_model="instant"' \
    --variant 'no-margin:planner.obstacle_margin=0.0' \
    --variant 'paper-gains:attitude.k_eta=[20.0,20.0,20.0],attitude.k_eta_dot=[10.0,10.0,10.0]'
sweep "${OUT}_literal" --config config/paper_literal.toml --seeds "$SEEDS" --workers "$WORKERS" \
    --variant defaults: --variant 'k_aux=0:planner.k_aux=0'
