"""MAVSDK (the `mavsdk` package: native binding, libmavsdk in the wheel) flies the SITL with its
stock calls: benchmarks/mavsdk_flow.py end to end, in real time (about 25 s of wall time).

connect, health().is_armable, arm, offboard start, attitude and attitude-rate setpoints,
offboard.stop() -> Hold, action.land() -> auto-disarm, action.takeoff() -> Hold at the takeoff
altitude, action.return_to_launch() -> lands at home -> auto-disarm.
"""
from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

from helpers.ports import free_udp_port

REPO = Path(__file__).resolve().parent.parent


def test_mavsdk_stock_flows_against_the_sitl():
    importlib.import_module("mavsdk")  # the test extra installs it: an ImportError is a failure
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "mavsdk_flow.py"),
                           "--sitl-port", str(free_udp_port())],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    out = proc.stdout
    print(out)
    assert proc.returncode == 0, (out + proc.stderr)[-4000:]
    for step in ("health().is_armable: True", "arm: accepted", "flight mode OFFBOARD",
                 "offboard.stop: accepted, flight mode HOLD", "action.land: on the ground",
                 "auto-disarmed", "action.takeoff: accepted, flight mode TAKEOFF",
                 "takeoff done: flight mode HOLD at", "flight mode RETURN_TO_LAUNCH",
                 "landed at home", "auto-disarmed: done"):
        assert step in out, f"missing step {step!r}"
