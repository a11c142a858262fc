#!/usr/bin/env bash
# Issue 34 part 2: the companion (link.autopilot = "ardupilot") against the bundled SITL as
# ArduCopter 4.5 (sitl.autopilot = "ardupilot"), lockstep over MAVLink (`twdrone sweep --mavlink`:
# each run is `twdrone sim`, the SITL a child process; the rows' reached_goal / collisions are the
# SITL's truth). The paper scenario on SEEDS (0-9) and the scenario library (config/scenarios/*.toml)
# on LIB_SEEDS (0-9); PX4=1 also runs the same seeds against the PX4 personality (the baseline).
# Rows in benchmarks/results/ardupilot_<name>/results.jsonl, provenance.json beside them.
#   NICE=19 WORKERS=1 benchmarks/ardupilot_sweeps.sh [paper|library|px4_paper|px4_library ...]
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
TW="nice -n ${NICE:-0} $TW"
SEEDS=${SEEDS:-0-9}
LIB_SEEDS=${LIB_SEEDS:-0-9}
WORKERS=${WORKERS:-1}
R=benchmarks/results/ardupilot_
AP=(--set 'sitl.autopilot="ardupilot"' --set 'link.autopilot="ardupilot"' --set link.configure_autopilot=true)
for what in "${@:-paper library}"; do
  for w in $what; do
    case $w in
      paper) sweep ${R}paper --mavlink --config config/scenarios/paper.toml --seeds "$SEEDS" \
                 --workers "$WORKERS" "${AP[@]}" --variant ardupilot: ;;
      library) sweep ${R}library --mavlink --scenarios config/scenarios --seeds "$LIB_SEEDS" \
                 --workers "$WORKERS" "${AP[@]}" --variant ardupilot: ;;
      px4_paper) sweep ${R}px4_paper --mavlink --config config/scenarios/paper.toml --seeds "$SEEDS" \
                 --workers "$WORKERS" --variant px4: ;;
      px4_library) sweep ${R}px4_library --mavlink --scenarios config/scenarios --seeds "$LIB_SEEDS" \
                 --workers "$WORKERS" --variant px4: ;;
      *) echo "unknown: $w (paper, library, px4_paper, px4_library)" >&2; exit 2 ;;
    esac
  done
done
