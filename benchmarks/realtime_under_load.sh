#!/bin/bash
# Issue 11's real-time target: `twdrone sim --realtime` on the paper scenario while one other
# CPU-bound process runs (as on a companion computer that also runs perception), 10 seeds, one
# run at a time. Rows (overruns, samples_used, loop jitter, success) in OUT/results.jsonl, the
# table and the overrun total in OUT/results.md, the run's provenance in OUT/provenance.json
# (taken before the competing process starts: its bench figure is the machine's).
#   bash benchmarks/realtime_under_load.sh [OUT] [extra twdrone sweep arguments, e.g. --set ...]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-${PY:-python}}
TW="$PY -m twdrone_mav.cli"
. benchmarks/provenance.sh
OUT=${1:-benchmarks/results/realtime_under_load}
shift || true
provenance_of "$OUT" --mavlink --realtime --seeds 0-9 --workers 1 "$@"
"$PY" -c 'while True: pass' &
HOG=$!
trap 'kill $HOG 2>/dev/null' EXIT
echo "competing process: pid $HOG; $(nproc) cpus; $(date -u +%FT%TZ)" >&2
$TW sweep --mavlink --realtime --seeds 0-9 --workers 1 --out "$OUT" "$@"
