"""`twdrone service unit|setup`: a companion computer that boots into the controller.

    twdrone service unit  [--config PATH] [--connect URL] [--user NAME] [--mission]   a systemd unit
    twdrone service setup [--connect URL]                                 the config and PX4 parameters

The unit runs `twdrone run --wait-vehicle 0` once per boot: it waits (saying so in the journal
every 30 s) for the serial device and the flight controller's HEARTBEAT, flies the config's
scenario, and exits; a run that fails (exit 1: refused, or an error) is retried after
RESTART_S. With --mission it adds `--duration 0`: after the scenario's goal the vehicle holds
there and flies each goal a GCS sends (`twdrone goal`, checked as every run-time goal is), for as
long as nobody stops it (systemctl stop), the pilot does not take it, and the battery allows
(safety.battery_return: back to the start, then the run ends). With log.segment_on_goal each
leg is a log segment of the one run. Its logs go to a folder per run under /var/lib/twdrone/runs, capped by log.keep_mb
(evidence/run_folders.py). README, "A companion computer that boots into it", walks through it.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from ..link.transport import parse_connection

STATE_DIR = "/var/lib/twdrone"
DEFAULT_CONFIG = "/etc/twdrone/vehicle.toml"
DEFAULT_CONNECT = "/dev/ttyAMA0:921600"    # a Raspberry Pi's UART on TELEM2 (a Jetson: /dev/ttyTHS1)
RESTART_S = 5


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="service_command", required=True)
    u = sub.add_parser("unit", help="print a systemd unit that runs the controller at boot")
    u.add_argument("--config", dest="unit_config", default=DEFAULT_CONFIG, help=f"the vehicle's config (default {DEFAULT_CONFIG})")
    u.add_argument("--connect", default=DEFAULT_CONNECT, help=f"the flight controller's link (default {DEFAULT_CONNECT})")
    u.add_argument("--user", default="twdrone", help="the account it runs as (in group dialout)")
    u.add_argument("--exe", default=None, help="the twdrone executable (default: this one)")
    u.add_argument("--mission", action="store_true",
                   help="stay up after the scenario's goal and fly the goals a GCS sends, until stopped")
    s = sub.add_parser("setup", help="print the vehicle config and the PX4 parameters for a companion on TELEM2")
    s.add_argument("--connect", default=DEFAULT_CONNECT, help=f"the flight controller's link (default {DEFAULT_CONNECT})")


def executable() -> str:
    """This twdrone's absolute path (a venv's bin/twdrone beside the running interpreter)."""
    beside = Path(sys.executable).parent / "twdrone"
    if beside.exists():
        return str(beside)
    return shutil.which("twdrone") or "/usr/local/bin/twdrone"


def unit_text(config: str, connect: str, user: str, exe: str, mission: bool = False) -> str:
    parse_connection(connect)   # a wrong URL is an error now, not at boot
    # a mission's figures: `twdrone plot RUN_FOLDER` later (an hour's take a minute to draw,
    # longer than systemd waits after a stop)
    until = " --duration 0 --no-plots" if mission else ""
    return f"""\
# twdrone-mav: the companion controller at boot. Install:
#   twdrone service unit > /etc/systemd/system/twdrone.service
#   systemctl daemon-reload && systemctl enable --now twdrone
# Journal: journalctl -u twdrone -f      Runs: {STATE_DIR}/runs/<start time>/
[Unit]
Description=twdrone-mav companion controller (MPPI planner, MAVLink to the flight controller)
After=local-fs.target
# retried for ever: a flight controller that comes late is waited for, not given up on
StartLimitIntervalSec=0

[Service]
Type=exec
User={user}
SupplementaryGroups=dialout
ExecStart={exe} run --config {config} --connect {connect} --wait-vehicle 0{until}
# once per boot: a completed run exits 0 and stays done; a refused or failed one is retried
Restart=on-failure
RestartSec={RESTART_S}
StateDirectory=twdrone
WorkingDirectory={STATE_DIR}
# numba's compiled kernels, where the service user may write (compiled once, then cached)
Environment=NUMBA_CACHE_DIR={STATE_DIR}/numba-cache
Environment=PYTHONUNBUFFERED=1
# SIGINT ends the loop at the next cycle; the vehicle is landed and disarmed, the log closed
KillSignal=SIGINT
TimeoutStopSec=30
# ahead of ordinary processes for the CPU (a negative Nice needs no capability under systemd)
Nice=-10
# planner.realtime_fifo: the control thread may take SCHED_FIFO up to this priority while it cycles
LimitRTPRIO=10

[Install]
WantedBy=multi-user.target
"""


def setup_text(connect: str) -> str:
    args = parse_connection(connect)
    baud = args.baud if args.kind == "serial" else 921600
    return f"""\
# {DEFAULT_CONFIG}: the vehicle's config for the service (twdrone service unit)
extends = "paper"                  # or your own tuned config
[link]
connection = "{connect}"
autopilot = "px4"
configure_autopilot = false        # refuse, naming each parameter, instead of setting them

[log]
dir = "{STATE_DIR}/runs/{{time}}"      # one folder per run
keep_mb = 2000                     # older runs' logs are deleted down to this (before and during a run)
segment_s = 600                    # a new log file every 10 min: a crash costs one file's tail
segment_on_goal = true             # (service unit --mission) and one per goal a GCS sends

# PX4 parameters for a companion on TELEM2 (set in QGroundControl, then reboot the autopilot):
#   MAV_1_CONFIG  = 102     (TELEM 2)
#   MAV_1_MODE    = 2       (Onboard: the companion's message set)
#   SER_TEL2_BAUD = {baud}  (the link's baud; 921600 recommended)
# and the parameters the companion checks before arming (README, "Autopilot parameters a
# wheeled drone needs"): COM_DISARM_PRFLT = -1, COM_DISARM_LAND = -1, COM_OF_LOSS_T <= 1.0.
# Time sync: PX4 answers TIMESYNC on this link; `twdrone check --connect {connect}` shows the
# clock offset and every other check before the first flight.
"""


def main_service(args) -> int:
    if args.service_command == "unit":
        print(unit_text(args.unit_config, args.connect, args.user, args.exe or executable(),
                        args.mission), end="")
    else:
        print(setup_text(args.connect), end="")
    return 0
