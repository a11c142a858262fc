#!/usr/bin/env bash
# Issue 18's tables of docs/results.md: generated courses and the three cases, one planner seed
# per course, in process (the cases over MAVLink in lockstep, 10 seeds). Development courses
# (tuned on): --seed 0 and --seed 1, 44 each; held out (never looked at while tuning): --seed
# 1000 and --seed 2000, 100 each. Rows in benchmarks/results/courses_*/ and cases_mavlink/, each
# run's provenance in provenance.json beside them (the courses' config digests included).
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
WORKERS=${WORKERS:-2}
TMP=$(mktemp -d)
courses() {   # courses SEED N OUT: write, fly, keep the certificates beside the rows
    $TW courses --seed "$1" --n "$2" --out "$TMP/$1"
    sweep "$3" --scenarios "$TMP/$1" --seeds 0-0 --workers "$WORKERS"
    cp "$TMP/$1/courses.json" "$3/"
}
if [ "${DEV:-0}" = 1 ]; then   # the development courses, as one sweep (seed 1's files as s1_*)
    $TW courses --seed 0 --n 44 --out "$TMP/dev"
    mv "$TMP/dev/courses.json" "$TMP/courses_seed0.json"
    $TW courses --seed 1 --n 44 --out "$TMP/dev1"
    for f in "$TMP"/dev1/*.toml; do mv "$f" "$TMP/dev/s1_$(basename "$f")"; done
    sweep benchmarks/results/courses_dev --scenarios "$TMP/dev" --seeds 0-0 --workers "$WORKERS"
    cp "$TMP/courses_seed0.json" benchmarks/results/courses_dev/
    cp "$TMP/dev1/courses.json" benchmarks/results/courses_dev/courses_seed1.json
fi
courses 1000 100 benchmarks/results/courses_1000
courses 2000 100 benchmarks/results/courses_2000
sweep benchmarks/results/cases_mavlink --mavlink --scenarios config/cases --seeds 0-9 --workers "$WORKERS"
rm -rf "$TMP"
