"""Digests of the planned commands of two runs, to show that a refactor changed no bit.

    python tests/helpers/command_digest.py           # prints {"paper_mavlink": ..., "gap_inprocess": ...}

paper_mavlink: `twdrone sim` (the paper scenario, lockstep over MAVLink, seed 0), the sha256 of
every cycle record's command (f, eta_d) and plan, read from the log with the mcap library alone.
gap_inprocess: the library's gap scenario in process (seed 0, 3 s), the sha256 of the planned
commands' float64 bytes. The script imports the project through a try of the old and the new
layout, so that the same file measures both sides of the move.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path


def paper_mavlink_digest(workdir: Path, seed: int = 0) -> str:
    out = workdir / "paper"
    subprocess.run([sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out),
                    "--seed", str(seed), "--set", "sitl.lockstep_stall_timeout=600"],   # no cold compile reaches it (COM_OF_LOSS_T is rewritten by the companion)
                   check=True, capture_output=True, timeout=900)
    return log_command_digest(out)   # the folder: a slow machine's run passes log.segment_s


def log_command_digest(path) -> str:
    """The digest of a log file, or of a run folder's segments in order."""
    from mcap.reader import make_reader
    from twdrone_mav.evidence.run_folders import segments
    h = hashlib.sha256()
    n = 0
    for segment in segments(path):
        with open(segment, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=["/twdrone/cycle"]):
                rec = json.loads(message.data)
                cmd = rec["command"]
                if cmd is None:   # a cycle that sent nothing: the vehicle left the companion's mode
                    raise AssertionError(f"cycle {rec['cycle']} sent no command (event {rec.get('event')})")
                h.update(struct.pack("<4d", cmd["f"], *cmd["eta_d"]))
                for p in (rec.get("plan") or {}).get("positions", []):
                    h.update(struct.pack("<3d", *p))
                n += 1
    return f"{h.hexdigest()}:{n}"


def gap_inprocess_digest(seed: int = 0, duration: float = 3.0) -> str:
    try:
        from twdrone_mav.tools.harness import run_closed_loop
        from twdrone_mav.settings import load_config
    except ImportError:
        from twdrone_mav.harness import run_closed_loop
        from twdrone_mav.params import load_config
    cfg = load_config("scenarios/gap")
    r = run_closed_loop(cfg, seed=seed, duration=duration)
    import numpy as np
    return hashlib.sha256(np.ascontiguousarray(r.commands, dtype=np.float64).tobytes()).hexdigest()


def host_cpu() -> str:
    import llvmlite.binding as llvm
    return llvm.get_host_cpu_name()


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        env_note = os.environ.get("NUMBA_NUM_THREADS")
        print(json.dumps({"cpu": host_cpu(), "NUMBA_NUM_THREADS": env_note,
                          "paper_mavlink": paper_mavlink_digest(Path(d)),
                          "gap_inprocess": gap_inprocess_digest()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
