"""`twdrone sim`: the paper scenario against the bundled SITL, over MAVLink on loopback.

Starts `python -m twdrone_mav.sitl` as a child process on a free loopback port (the SITL binds
port 0 and prints the port it got), runs the companion loop against it (lockstep unless
--realtime), stops the SITL at the end, also on error, and writes DIR/log.mcap, DIR/summary.json
and the plots. Exit status 0 when the run completed, whatever its outcome.

The child runs in the user's working directory with the same (absolute) paths as the parent, and
`python -P`, so a folder of the user's never shadows a module. A SITL that exits before it is
stopped is reported as such (SitlError, with the last lines of DIR/sitl.log), whatever the
companion saw of it (no heartbeat, no telemetry).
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

from ..errors import SitlError
from ..evidence.run_folders import new_run_folder
from ..control.session import exit_code, load_run_config, print_summary, run_session, udp_depth_source

SITL_START_TIMEOUT_S = 30.0
LOG_TAIL_LINES = 15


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

    def __init__(self, args, out: Path, lockstep: bool, nice: int = 0, extra=()):
        """nice: the SITL's nice value (`--nice`; sitl_nice() chooses it for `twdrone sim`);
        extra: --set items after the user's (sim_depth's wiring)."""
        out = Path(out).resolve()
        self.truth_path = out / "sitl_truth.json"
        self.log_path = out / "sitl.log"
        cmd = [sys.executable, "-P", "-m", "twdrone_mav.sitl", "--listen", "udpin:127.0.0.1:0",
               "--truth", str(self.truth_path), "--parent", str(os.getpid())]
        if args.config:
            cmd += ["--config", str(Path(args.config).resolve())]
        for item in [*args.overrides, *extra]:
            cmd += ["--set", item]
        if lockstep:
            cmd.append("--lockstep")
        if nice:
            cmd += ["--nice", str(nice)]
        self.cmd = cmd
        self.proc = None
        self.url = None
        self._stopping = False

    def __enter__(self):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = open(self.log_path, "w")
        # its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches only
        # us, so the controller lands and disarms against a live SITL before stopping it
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env=env, process_group=0)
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
        code = self.proc.poll()
        self.stop()
        how = f"exited with code {code}" if code is not None else \
            f"did not say it was listening within {SITL_START_TIMEOUT_S:.0f} s"
        raise SitlError(f"the bundled SITL ({' '.join(self.cmd[1:4])}) {how}{self.log_tail()}")

    def exit_code(self) -> int | None:
        """The SITL's exit code if it ended before stop() was called, else None (still running)."""
        if self.proc is None or self._stopping:
            return None
        return self.proc.poll()

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> str:
        """': the last lines of sitl.log' as text for an error message (or where to look)."""
        self._log.flush()
        try:
            tail = self.log_path.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            tail = []
        if not tail:
            return f"; its log {self.log_path} is empty"
        return f"; the last lines of {self.log_path}:\n" + "\n".join("  | " + t for t in tail)

    def early_exit_error(self, cause: BaseException | None = None) -> SitlError | None:
        """A SitlError naming the SITL, its exit code and its log's tail, if it exited early."""
        code = self.exit_code()
        if code is None:
            return None
        seen = f" (the controller then reported {type(cause).__name__}: {cause})" if cause else ""
        return SitlError(f"the bundled SITL exited early with code {code} while the run was "
                         f"going on{seen}{self.log_tail()}")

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
            if self.proc.poll() is None:
                self._stopping = True
            stop_process(self.proc)

    def __exit__(self, *exc):
        self.stop()
        self._log.close()


def sitl_nice(cfg, lockstep: bool) -> int:
    """The bundled SITL's nice: 0, or in real time with sitl.sim_nice the companion's
    planner.realtime_nice (the autopilot's stand-in then never starves behind the companion,
    but on a slow machine it takes the companion's share: measured, docs/results.md)."""
    return cfg.planner.realtime_nice if not lockstep and cfg.sitl.sim_nice else 0


def sim_depth(cfg):
    """(source, SITL overrides, companion overrides) wiring the SITL's depth camera to the
    companion: with sitl.depth_camera.enabled and sensing.enabled (and sensing.depth.source
    "none" or "sitl"), a UdpDepthSource on a free loopback port, which the SITL sends to;
    otherwise no source, and a camera the companion does not read sends nothing."""
    if not cfg.sitl.depth_camera.enabled:
        return None, (), ()
    if not cfg.sensing.enabled or cfg.sensing.depth.source not in ("none", "sitl"):
        return None, ("sitl.depth_camera.port=0",), ()
    source = udp_depth_source("127.0.0.1", 0)
    return source, ('sitl.depth_camera.address="127.0.0.1"', f"sitl.depth_camera.port={source.port}"), \
        ('sensing.depth.source="sitl"', 'sensing.depth.address="127.0.0.1"',
         f"sensing.depth.port={source.port}")


def main_sim(args) -> int:
    lockstep = not args.realtime
    cfg = load_run_config(args)
    out = new_run_folder(args.out, cfg).resolve()
    out.mkdir(parents=True, exist_ok=True)
    depth, to_sitl, to_companion = sim_depth(cfg)
    try:
        return _fly(args, out, lockstep, cfg, depth, to_sitl, to_companion)
    finally:
        if depth is not None:
            depth.close()


def _fly(args, out, lockstep, cfg, depth, to_sitl, to_companion) -> int:
    with SitlProcess(args, out, lockstep, nice=sitl_nice(cfg, lockstep), extra=to_sitl) as sitl:
        cfg = load_run_config(args, connect=sitl.url, extra=to_companion)
        died = []

        def truth():
            died.append(sitl.early_exit_error())
            sitl.stop()  # its last truth write happens on SIGTERM
            return sitl.truth() if died[0] is None else None

        try:
            summary, out = run_session(args, sitl.url, lockstep, cfg=cfg, truth_reader=truth,
                                       land_at_end=not lockstep, out=out, depth=depth,
                                       write_figures=not getattr(args, "no_plots", False))
        except Exception as exc:
            error = sitl.early_exit_error(exc)
            if error is not None:
                raise error from exc
            raise
    print_summary(summary, out)
    if died and died[0] is not None:
        raise died[0]  # after the summary (from telemetry): the run's log and figures are written
    return exit_code(summary)
