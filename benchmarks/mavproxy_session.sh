#!/usr/bin/env bash
# Issue 34: MAVProxy (ArduPilot's own GCS) against the bundled SITL as ArduCopter
# (`twdrone sitl --set sitl.autopilot="ardupilot"`), headless: its commands fed on stdin, a few
# seconds apart, as a person at its prompt would type them (auto-disarm off first: DISARM_DELAY 0,
# so that the vehicle stays armed on the ground until LAND disarms it). What MAVProxy printed goes to
# benchmarks/results/ardupilot_mavproxy/session.txt (OUT=...); the SITL's own output to this script's.
#
# MAVProxy is not a dependency of the project: it is installed here, without its dependencies
# (its map, console and 3-D modules pull in opencv, vtk and wxPython; the prompt needs none of
# them), into MP_LIB (default /tmp/mavproxy-lib) with the venv's pip, and run with the venv's
# Python, so it uses the project's own pymavlink. PyPI must be reachable the first time.
#   NICE=19 benchmarks/mavproxy_session.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
MP_LIB=${MP_LIB:-/tmp/mavproxy-lib}
PORT=${PORT:-14777}
OUT=${OUT:-benchmarks/results/ardupilot_mavproxy/session.txt}
NICE="nice -n ${NICE:-0}"
if [ ! -f "$MP_LIB/bin/mavproxy.py" ]; then
    $NICE "$PY" -m pip install -q --target "$MP_LIB" --no-deps MAVProxy
fi
mkdir -p "$(dirname "$OUT")"
STATE=$(mktemp -d)
$NICE "$PY" -m twdrone_mav.cli sitl --set 'sitl.autopilot="ardupilot"' --listen "udpin:127.0.0.1:$PORT" &
SITL=$!
trap 'kill $SITL 2>/dev/null; wait $SITL 2>/dev/null; rm -rf "$STATE"' EXIT
sleep 5
{
    echo "# $(date -u +%FT%TZ) MAVProxy $(PYTHONPATH=$MP_LIB "$PY" -c 'import importlib.metadata as m; print(m.version("MAVProxy"))') with pymavlink $("$PY" -c 'import importlib.metadata as m; print(m.version("pymavlink"))')"
    echo "# mavproxy.py --master=udpout:127.0.0.1:$PORT against twdrone sitl --set sitl.autopilot=\"ardupilot\""
    echo "# stdin: mode; param set DISARM_DELAY 0; mode GUIDED_NOGPS; arm throttle; status HEARTBEAT; param show GUID_OPTIONS; param set GUID_OPTIONS 8; param show GUID_OPTIONS; mode LOITER; mode BRAKE; mode LAND; status HEARTBEAT"
    # the parameters first (MAVProxy asks by FTP, which the SITL does not serve, then by PARAM_REQUEST_LIST)
    (sleep 12; echo "mode"; sleep 1; echo "param set DISARM_DELAY 0"; sleep 1; echo "mode GUIDED_NOGPS"; sleep 2
     echo "arm throttle"; sleep 3; echo "status HEARTBEAT"; sleep 1; echo "param show GUID_OPTIONS"; sleep 1
     echo "param set GUID_OPTIONS 8"; sleep 1; echo "param show GUID_OPTIONS"; sleep 1; echo "mode LOITER"; sleep 2
     echo "mode BRAKE"; sleep 2; echo "mode LAND"; sleep 3; echo "status HEARTBEAT"; sleep 1) |
        PYTHONPATH=$MP_LIB timeout 60 $NICE "$PY" "$MP_LIB/bin/mavproxy.py" \
            --master="udpout:127.0.0.1:$PORT" --state-basedir="$STATE" 2>&1 |
        grep -v '^Unloading module' || true
} > "$OUT"
cat "$OUT"
