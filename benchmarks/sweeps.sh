#!/usr/bin/env bash
# The control-quality tables of docs/results.md: the scenario library and the paper-scenario ablations,
# 10 seeds each, in process (twdrone sweep; rows in benchmarks/results/sweep_*/results.jsonl,
# each run's provenance in provenance.json beside them).
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
SEEDS=${SEEDS:-0-9}
WORKERS=${WORKERS:-2}
sweep benchmarks/results/sweep_library --scenarios config/scenarios --seeds "$SEEDS" --workers "$WORKERS" \
    --variant defaults: --variant 'fixed-lambda:planner.temperature="fixed"' \
    --variant 'no-guide:planner.guide=false'
sweep benchmarks/results/sweep_ablations --config config/scenarios/paper.toml --seeds "$SEEDS" --workers "$WORKERS" \
    --variant 'k_aux=0:planner.k_aux=0' \
    --variant 'paper-mppi:planner.temperature="fixed",planner.noise_corr=0.0,planner.smoothing_window=0,planner.w_energy=0.0,planner.guide=false' \
    --variant 'spread-lambda:planner.temperature="spread"' \
    --variant 'ess-1%:planner.ess_target=0.01' \
    --variant 'white-noise:planner.noise_corr=0.0' \
    --variant 'no-smoothing:planner.smoothing_window=0' \
    --variant 'rate-cost:planner.w_du=[1.0, 100.0, 100.0, 100.0]' \
    --variant 'no-energy:planner.w_energy=0.0' \
    --variant 'no-guide:planner.guide=false'
