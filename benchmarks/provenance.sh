# Sourced by the benchmark shell scripts (run from the repository root): a sweep's provenance
# written beside its rows as it starts (benchmarks/provenance.py: the convention's point 2).
#   sweep OUT ARGS...          OUT/provenance.json gets this run's record, then twdrone sweep ARGS --out OUT
#   provenance_of OUT ARGS...  the record alone (then run the sweep yourself: realtime_under_load.sh
#                              takes it before its competing process starts, so the bench is the machine's)
# TW: the twdrone command (default: the venv's); PY: the Python that runs provenance.py.
TW=${TW:-".venv/bin/python -m twdrone_mav.cli"}
if [ -z "${PY:-}" ]; then
    if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
provenance_of() {
    local out=$1; shift
    mkdir -p "$out"
    "$PY" benchmarks/provenance.py --out "$out/provenance.json" -- "$@" --out "$out"
}
sweep() {
    local out=$1; shift
    provenance_of "$out" "$@"
    $TW sweep "$@" --out "$out"
}
