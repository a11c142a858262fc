"""`twdrone sim`: the paper scenario against the bundled SITL, over MAVLink on loopback.

Starts `python -m sitl` as a child process on a free loopback port (the SITL binds port 0 and
prints the port it got), runs the companion loop against it (lockstep unless --realtime), stops
the SITL at the end, also on error, and writes DIR/log.mcap, DIR/summary.json and the plots.
Exit status 0 when the run completed, whatever its outcome.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from .errors import LinkError
from .session import load_run_config, print_summary, run_session

SITL_START_TIMEOUT_S = 30.0


def stop_process(proc, timeout: float = 10.0) -> None:
    """SIGTERM a child (the SITL writes its last truth and closes), SIGKILL it if it hangs."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class SitlProcess:
    """The bundled SITL as a child process; a context manager that always stops it."""

    def __init__(self, args, out: Path, lockstep: bool):
        self.truth_path = out / "sitl_truth.json"
        self.log_path = out / "sitl.log"
        cmd = [sys.executable, "-m", "sitl", "--listen", "udpin:127.0.0.1:0",
               "--truth", str(self.truth_path), "--parent", str(os.getpid())]
        if args.config:
            cmd += ["--config", args.config]
        for item in args.overrides:
            cmd += ["--set", item]
        if lockstep:
            cmd.append("--lockstep")
        self.cmd = cmd
        self.proc = None
        self.url = None

    def __enter__(self):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = open(self.log_path, "w")
        # its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches only
        # us, so the controller lands and disarms against a live SITL before stopping it
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env=env, cwd=Path(__file__).resolve().parent.parent,
                                     process_group=0)
        self.url = self._wait_for_port()
        # keep draining its stdout so the child never blocks on a full pipe
        threading.Thread(target=self._drain, daemon=True).start()
        return self

    def _wait_for_port(self) -> str:
        deadline = time.monotonic() + SITL_START_TIMEOUT_S
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                if self.proc.poll() is not None:
                    break
                continue
            m = re.search(r"listening on udpin:([\d.]+):(\d+)", line)
            if m:
                return f"udpout:{m.group(1)}:{m.group(2)}"
        self.stop()
        raise LinkError(f"the bundled SITL did not start (see {self.log_path}): "
                        f"{self.log_path.read_text()[-500:]}")

    def _drain(self):
        for _ in self.proc.stdout:
            pass

    def truth(self):
        try:
            return json.loads(self.truth_path.read_text())
        except (OSError, ValueError):
            return None

    def stop(self):
        if self.proc:
            stop_process(self.proc)

    def __exit__(self, *exc):
        self.stop()
        self._log.close()


def main_sim(args) -> int:
    lockstep = not args.realtime
    cfg = load_run_config(args)
    out = Path(args.out or cfg.log.dir)
    out.mkdir(parents=True, exist_ok=True)
    with SitlProcess(args, out, lockstep) as sitl:
        cfg = load_run_config(args, connect=sitl.url)

        def truth():
            sitl.stop()  # its last truth write happens on SIGTERM
            return sitl.truth()

        summary, out = run_session(args, sitl.url, lockstep, cfg=cfg, truth_reader=truth,
                                   land_at_end=not lockstep,
                                   write_figures=not getattr(args, "no_plots", False))
    print_summary(summary, out)
    return 0
