#!/usr/bin/env bash
# Issue 32's tables of docs/results.md: courses and the scenario library with every obstacle
# hidden from the companion (sitl.hide_scenario_obstacles), flown in process on what it sees:
# "sensed" (the SITL's range ring and depth camera into the map), "ring" (the ring alone),
# "blind" (no sensing: the baseline); and a person crossing the paper scenario's path
# (benchmarks/crossing.py), "sensed" with and without tracking; the first 20 of the courses again,
# sensed, over MAVLink in lockstep (courses_mavlink). Tuned on: courses --seed 2000
# --n 40 and crossing --seed 100 (the guide's rebuild on the map, the seen-free rule for lifts,
# the tracker's constants); held out: courses --seed 1000 --n 100, the library's 8 scenarios x
# seeds 0-9 and crossing --seed 0. Rows in benchmarks/results/sensing_*/, each run's provenance
# beside them.
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/provenance.sh
WORKERS=${WORKERS:-2}
N=${N:-100}
# TABLES: which tables to make (default all eleven; e.g. TABLES=crossing for the walker's alone)
ALL="courses courses_mavlink library library_15s crossing courses_unseen_cost library_unseen_cost crossing_unseen_cost"
ALL+=" fresh_courses fresh_library fresh_crossing"
TABLES=${TABLES:-$ALL}
want() { [[ " $TABLES " == *" $1 "* ]]; }
for t in $TABLES; do
    case " $ALL " in *" $t "*) ;;
    *) echo "sensing.sh: no table '$t' ($ALL)" >&2
       exit 2 ;;
    esac
done
TMP=$(mktemp -d)
HIDDEN=(--set sitl.hide_scenario_obstacles=true)
SENSED='sensed:sensing.enabled=true,sitl.depth_camera.enabled=true'
VARIANTS=(--variant "$SENSED"
          --variant 'ring:sensing.enabled=true' --variant 'blind:sensing.enabled=false')
# twdrone sweep resumes a folder (keeps its rows): each table is made whole, at one commit
if want courses; then
    rm -rf benchmarks/results/sensing_courses_1000
    $TW courses --seed 1000 --n "$N" --out "$TMP/1000"
    sweep benchmarks/results/sensing_courses_1000 --scenarios "$TMP/1000" --seeds 0-0 --workers "$WORKERS" \
        "${HIDDEN[@]}" "${VARIANTS[@]}"
    cp "$TMP/1000/courses.json" benchmarks/results/sensing_courses_1000/
fi
# the first N_MAVLINK of the same held-out courses (the same files: a course depends on the seed
# and its index only), sensed, each as `twdrone sim` over MAVLink in lockstep
if want courses_mavlink; then
    rm -rf benchmarks/results/sensing_courses_1000_mavlink
    $TW courses --seed 1000 --n "${N_MAVLINK:-20}" --out "$TMP/1000_mavlink" > /dev/null
    sweep benchmarks/results/sensing_courses_1000_mavlink --scenarios "$TMP/1000_mavlink" --seeds 0-0 \
        --workers "$WORKERS" --mavlink "${HIDDEN[@]}" \
        --variant "$SENSED"
    cp "$TMP/1000_mavlink/courses.json" benchmarks/results/sensing_courses_1000_mavlink/
fi
if want library; then
    rm -rf benchmarks/results/sensing_library
    sweep benchmarks/results/sensing_library --scenarios config/scenarios --seeds 0-9 --workers "$WORKERS" \
        "${HIDDEN[@]}" "${VARIANTS[@]}"
fi
# the library again with 15 s instead of the paper's 10 (every library scenario extends paper.toml):
# told nothing, the companion explores; run after the 10 s rows were seen, as a figure, not tuned on
if want library_15s; then
    rm -rf benchmarks/results/sensing_library_15s
    sweep benchmarks/results/sensing_library_15s --scenarios config/scenarios --seeds 0-9 --workers "$WORKERS" \
        "${HIDDEN[@]}" --variant 'sensed:sensing.enabled=true,sitl.depth_camera.enabled=true,scenario.duration=15'
fi
if want crossing; then
    rm -rf benchmarks/results/sensing_crossing
    $PY benchmarks/crossing.py --seed 0 --n 20 --out "$TMP/crossing" > /dev/null
    sweep benchmarks/results/sensing_crossing --scenarios "$TMP/crossing" --seeds 0-0 --workers "$WORKERS" \
        --variant "$SENSED" \
        --variant 'untracked:sensing.enabled=true,sitl.depth_camera.enabled=true,sensing.track=false'
fi
# the opt-in sensing.unseen_lift_cost (UNSEEN_COST, default 1: chosen on the library's seeds 100-104,
# crossing --seed 100..500 and courses --seed 2000, 4000, against 1.5 and 2) on the held-out
# courses, library and crossing (2 was run on them before: the rows of 2026-12-25 11:39-11:55)
UNSEEN_COST=${UNSEEN_COST:-1}
UNSEEN="$SENSED,sensing.unseen_lift_cost=$UNSEEN_COST"
BESIDE=(--variant "$SENSED" --variant "${UNSEEN/sensed:/unseen_cost:}")   # the fresh tables' pair
if want courses_unseen_cost; then
    rm -rf benchmarks/results/sensing_courses_1000_unseen_cost
    $TW courses --seed 1000 --n "$N" --out "$TMP/1000_unseen" > /dev/null
    sweep benchmarks/results/sensing_courses_1000_unseen_cost --scenarios "$TMP/1000_unseen" --seeds 0-0 \
        --workers "$WORKERS" "${HIDDEN[@]}" --variant "$UNSEEN"
    cp "$TMP/1000_unseen/courses.json" benchmarks/results/sensing_courses_1000_unseen_cost/
fi
if want library_unseen_cost; then
    rm -rf benchmarks/results/sensing_library_unseen_cost
    sweep benchmarks/results/sensing_library_unseen_cost --scenarios config/scenarios --seeds 0-9 \
        --workers "$WORKERS" "${HIDDEN[@]}" --variant "$UNSEEN"
fi
if want crossing_unseen_cost; then
    rm -rf benchmarks/results/sensing_crossing_unseen_cost
    $PY benchmarks/crossing.py --seed 0 --n 20 --out "$TMP/crossing_unseen" > /dev/null
    sweep benchmarks/results/sensing_crossing_unseen_cost --scenarios "$TMP/crossing_unseen" --seeds 0-0 \
        --workers "$WORKERS" --variant "$UNSEEN"
fi
# fresh sets, never run before the opt-in's cost was chosen (2026-12-25): the defaults ("sensed")
# and the opt-in side by side, so neither is judged on sets the other was tuned or looked at on
if want fresh_courses; then
    rm -rf benchmarks/results/sensing_fresh_courses_5000
    $TW courses --seed 5000 --n "$N" --out "$TMP/5000" > /dev/null
    sweep benchmarks/results/sensing_fresh_courses_5000 --scenarios "$TMP/5000" --seeds 0-0 \
        --workers "$WORKERS" "${HIDDEN[@]}" "${BESIDE[@]}"
    cp "$TMP/5000/courses.json" benchmarks/results/sensing_fresh_courses_5000/
fi
if want fresh_library; then
    rm -rf benchmarks/results/sensing_fresh_library
    sweep benchmarks/results/sensing_fresh_library --scenarios config/scenarios --seeds 10-19 \
        --workers "$WORKERS" "${HIDDEN[@]}" "${BESIDE[@]}"
fi
if want fresh_crossing; then
    rm -rf benchmarks/results/sensing_fresh_crossing
    $PY benchmarks/crossing.py --seed 600 --n 20 --out "$TMP/crossing_600" > /dev/null
    sweep benchmarks/results/sensing_fresh_crossing --scenarios "$TMP/crossing_600" --seeds 0-0 \
        --workers "$WORKERS" "${BESIDE[@]}"
fi
rm -rf "$TMP"
