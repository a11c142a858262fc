"""How tests start the controller and the SITL as child processes.

A real-time child is timed by the wall clock, so it runs without coverage's line tracing (which
slows the very loop such a test times; its code paths are covered in process, on a fake clock,
tests/helpers/inprocess.py); so do the long lockstep flights, whose code the short traced ones cover
(coverage only costs CI time there). A lockstep run gets a setpoint-loss timeout no slow machine
reaches: the SITL's failsafe counts wall time even in lockstep, and a planning step stalled for
0.5 s by a loaded machine would otherwise end the run's determinism (the failsafe itself is
tested in real time, test_sitl_server.py and test_control_loop.py).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

LOCKSTEP_ARGS = ("--set", "sitl.lockstep_stall_timeout=600.0")   # not even a cold numba cache under coverage (the companion rewrites COM_OF_LOSS_T to 0.5 s, so only the lockstep floor holds)
_COVERAGE_VARS = ("COVERAGE_PROCESS_CONFIG", "COVERAGE_PROCESS_START")


def untraced_env(**extra) -> dict:
    """os.environ without the variables that make coverage measure a child process."""
    env = {k: v for k, v in os.environ.items() if k not in _COVERAGE_VARS}
    env.update(extra)
    return env


def lockstep_sim(out, *sets, duration: float) -> tuple:
    """`twdrone sim` in lockstep into out with --set KEY=VALUE for each of sets: (the finished
    process, its summary.json), after asserting it exited 0."""
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), "--quiet", "--no-plots",
           "--set", f"scenario.duration={duration}", *(a for kv in sets for a in ("--set", kv)),
           *LOCKSTEP_ARGS]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done, json.loads((Path(out) / "summary.json").read_text())
