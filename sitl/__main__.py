"""`twdrone sitl` / `python -m twdrone_mav.sitl`: run the SITL vehicle as a MAVLink autopilot.

    python -m twdrone_mav.sitl [--config F] [--set k=v ...] [--listen URL ...] [--lockstep] [--truth FILE]

(The checkout's sitl/ folder installs as the package twdrone_mav.sitl; inside it, imports of its
own modules are relative so that it works under either name.) `twdrone sitl` takes its arguments
from add_arguments() here; this module never imports the `twdrone` command line.

--listen is repeatable (udpin:, udpout:, tcpin:, /dev/...:BAUD; sitl/links.py routes between
them). Prints one line, `twdrone-sitl: listening on URL[, URL...] (...)`, once every link is open
(with the real port where a URL asked for port 0). SIGTERM and SIGINT stop it cleanly: the
ground-truth file is written a last time and the links closed.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from twdrone_mav.settings import add_config_arguments, load_config
from twdrone_mav.link.signing import load_signing_key
from twdrone_mav.messages import log_to_stderr

TRUTH_PERIOD = 1.0  # s of wall time between ground-truth writes


def write_truth(path: str | Path, truth: dict) -> None:
    """Write the ground-truth JSON atomically (tmp file in the same folder, then os.replace)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(truth, indent=1, allow_nan=False))
    os.replace(tmp, path)


DEFAULT_LISTEN = "udpin:127.0.0.1:14540"


def listen_urls(args) -> list[str]:
    listen = getattr(args, "listen", None) or [DEFAULT_LISTEN]
    return [listen] if isinstance(listen, str) else list(listen)


def bound_urls(server) -> str:
    """The links' URLs with the ports their sockets really got (port 0 binds a free port)."""
    return ", ".join(p.bound_url() for p in server.ports)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The SITL's command-line arguments (`twdrone sitl` and `python -m twdrone_mav.sitl`)."""
    add_config_arguments(p)
    p.add_argument("--listen", action="append", default=None, metavar="URL",
                   help="a link to serve on, repeatable: udpin:HOST:PORT, udpout:HOST:PORT, "
                        f"tcpin:HOST:PORT or /dev/PATH:BAUD (default {DEFAULT_LISTEN})")
    p.add_argument("--lockstep", action="store_true", help="advance one control period per setpoint")
    p.add_argument("--parent", type=int, default=None, metavar="PID",
                   help="exit when process PID (the one that started the SITL) is gone")
    p.add_argument("--truth", default=None, metavar="FILE",
                   help="write the ground truth as JSON to FILE every second and on exit")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="run at nice N (negative: a higher priority, needs CAP_SYS_NICE; "
                        "refused, said on stderr); `twdrone sim --realtime` passes the "
                        "companion's planner.realtime_nice with sitl.sim_nice")


def apply_nice(nice: int) -> int:
    """The SITL at nice `nice` before it starts a thread (threads inherit their creator's);
    returns the nice it runs at. A refusal is said on stderr, never silent."""
    if nice == 0 or not hasattr(os, "setpriority"):
        return os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else 0
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        print(f"twdrone-sitl: nice {nice} refused ({exc.strerror}): running at nice "
              f"{os.getpriority(os.PRIO_PROCESS, 0)}", file=sys.stderr, flush=True)
    return os.getpriority(os.PRIO_PROCESS, 0)


def make_server(args, cfg=None):
    from .server import SitlServer
    cfg = cfg or load_config(args.config, args.overrides)
    key = load_signing_key(cfg.link.signing_key_file) if cfg.link.signing_key_file else None
    truth = getattr(args, "truth", None)   # sitl.dataflash = true writes sitl.bin beside it
    return SitlServer(cfg, listen_urls(args), lockstep=args.lockstep, key=key,
                      log_dir=Path(truth).resolve().parent if truth else None)


class _TruthWriter:
    """on_tick hook: writes the truth file every TRUTH_PERIOD of wall time."""

    def __init__(self, path):
        self.path = path
        self.next = 0.0

    def __call__(self, server):
        now = time.monotonic()
        if self.path and now >= self.next:
            write_truth(self.path, server.truth())
            self.next = now + TRUTH_PERIOD


def warm_up_kernels(cfg) -> None:
    """Compile (or load from numba's cache) the plant and the attitude law before serving, so the
    first setpoint is answered at once and no client's command times out behind a compile."""
    import numpy as np

    from .plant import Plant
    from twdrone_mav.model.attitude import attitude_torque

    plant = Plant(cfg.vehicle, cfg.scenario.obstacles, cfg.sitl.plant_dt, np.zeros(12))
    x = plant.x
    attitude_torque(x[3:6].copy(), x[9:12].copy(), np.zeros(3), np.zeros(3),
                    np.asarray(cfg.vehicle.J, dtype=float), np.ones(3), np.ones(3))
    plant.step(0.0, np.zeros(3))
    airborne = Plant(cfg.vehicle, (), cfg.sitl.plant_dt, np.r_[0, 0, 0.0005, np.zeros(5), -1.0, 0, 0, 0])
    airborne.step(0.0, np.zeros(3))  # the touchdown path
    if cfg.sitl.plant == "mujoco":   # its conversion kernels
        from .mujoco_plant import MujocoPlant
        MujocoPlant(cfg.vehicle, (), cfg.sitl.plant_dt, np.zeros(12)).step(0.0, np.zeros(3))


def main_sitl(args) -> int:
    apply_nice(getattr(args, "nice", 0))
    server = make_server(args)
    warm_up_kernels(server.cfg if hasattr(server, "cfg") else load_config(args.config, args.overrides))
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    parent = getattr(args, "parent", None)
    if parent:
        threading.Thread(target=_watch_parent, args=(parent, stop), daemon=True).start()
    truth_path = getattr(args, "truth", None)
    mode = "lockstep" if args.lockstep else "real time"
    signed = ", signed" if server.signed else ""
    depth = getattr(server, "depth", None)   # [sitl.depth_camera]'s frames, beside MAVLink
    camera = f", depth camera to udp {depth.to[0]}:{depth.to[1]}" if depth is not None else ""
    print(f"twdrone-sitl: listening on {bound_urls(server)} ({mode}{signed}{camera})", flush=True)
    try:
        server.serve(stop.is_set, on_tick=_TruthWriter(truth_path))
    finally:
        if truth_path:
            write_truth(truth_path, server.truth())
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _watch_parent(pid: int, stop: threading.Event, period: float = 0.5) -> None:
    """Stop when the process that started us is gone (`twdrone sim` killed with kill -9 would
    otherwise leave an orphaned real-time SITL running)."""
    while not stop.wait(period):
        if os.getppid() != pid:
            stop.set()


def main(argv=None) -> int:
    from twdrone_mav.errors import TwdroneError
    from twdrone_mav.settings import ConfigError
    parser = argparse.ArgumentParser(prog="python -m twdrone_mav.sitl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    log_to_stderr()   # this process's own entry: the SITL's messages (faults, stalls) on stderr
    args = parser.parse_args(argv)
    try:
        return main_sitl(args)
    except (ConfigError, TwdroneError) as exc:  # the same one-line errors as `twdrone sitl`
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
