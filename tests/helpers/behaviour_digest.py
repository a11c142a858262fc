"""Digests of what a refactor must not change, beyond tests/helpers/command_digest.py's two:

    python tests/helpers/behaviour_digest.py OUT.json

- sitl_inprocess: the paper scenario in process against the SITL's vehicle model (seed 1, 6 s):
  the commands, the disturbance estimates and the outcome on the plant;
- torque_mavlink: `twdrone sim` with link.output = "torque" (seed 2, 4 s): every logged command;
- summary / log_summary / replay: the paper run's summary.json (less what depends on the clock),
  `replay`'s summary of its log and its report.
Compare two files with `diff`; equal files mean no bit of those changed.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from command_digest import log_command_digest

CLOCK_KEYS = {"plan_ms", "log", "version", "sitl_cpu_per_sim_s", "link", "realtime",
              "loop_jitter_ms", "guide", "battery"}  # battery: readings arrive on wall time


def _sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def sitl_inprocess() -> dict:
    from twdrone_mav.settings import load_config
    from twdrone_mav.tools.harness import run_sitl_closed_loop
    r = run_sitl_closed_loop(load_config(None), seed=1, duration=6.0)
    return {"commands": _sha(r.commands), "states": _sha(r.states),
            "disturbance": None if r.disturbance is None else _sha(r.disturbance),
            "outcome": [r.reached_goal, r.final_distance, r.final_speed, r.collisions,
                        r.min_clearance, r.max_altitude, r.flight_time, r.cycles],
            "quality": r.quality}


def _sim(out: Path, *extra) -> None:
    subprocess.run([sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), *extra,
                    "--set", "sitl.lockstep_stall_timeout=600"], check=True, capture_output=True,
                   timeout=900)


def main() -> int:
    out = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        _sim(d / "torque", "--seed", "2", "--set", 'link.output="torque"', "--set",
             "scenario.duration=4.0")
        out["torque_mavlink"] = log_command_digest(d / "torque" / "log.mcap")
        _sim(d / "paper", "--seed", "0")
        summary = json.loads((d / "paper" / "summary.json").read_text())
        out["summary"] = {k: v for k, v in summary.items() if k not in CLOCK_KEYS}
        out["summary"]["config"]["link"].pop("connection")   # a free port each run
        from twdrone_mav.tools.replay import replay_log
        _, log_summary, report = replay_log(d / "paper" / "log.mcap")
        out["log_summary"] = {k: v for k, v in log_summary.items()
                              if k not in ("log", "plan_ms", "t_wall_last")}
        out["replay"] = dataclasses.asdict(report)
    out["sitl_inprocess"] = sitl_inprocess()
    Path(sys.argv[1]).write_text(json.dumps(out, indent=1, sort_keys=True, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
