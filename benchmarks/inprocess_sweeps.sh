#!/usr/bin/env bash
# The in-process 10-seed sweeps behind the README's deviation table (results/inprocess_*.json).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
SEEDS=${SEEDS:-10}
mkdir -p benchmarks/results
run() { name=$1; shift; $PY benchmarks/paper_sweep.py --seeds "$SEEDS" --json "$@" > "benchmarks/results/inprocess_$name.json"; }
run default
run no_aux --set planner.k_aux=0
run instant_model --set 'planner.attitude_model="instant"'
run no_margin --set planner.obstacle_margin=0.0
run paper_gains_second_order --set 'attitude.k_eta=[20.0,20.0,20.0]' --set 'attitude.k_eta_dot=[10.0,10.0,10.0]'
run paper_literal --config config/paper_literal.toml
run paper_literal_no_aux --config config/paper_literal.toml --set planner.k_aux=0
