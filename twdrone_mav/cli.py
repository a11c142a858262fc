"""The `twdrone` command line (docs/design.md section 4). Each subcommand lives in its own module;
this file only parses arguments, sets up what the library's log messages print (log_to_stderr)
and turns the project's errors into `Type: message`, exit 1. What `twdrone --help` says to a
user is DESCRIPTION and EPILOG below, not this docstring."""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from . import __version__
from .errors import PathError
from .messages import LIBRARY_LOGGER, _CurrentStderr, log_to_stderr  # noqa: F401 - importable from the CLI
from .settings import ConfigError, add_config_arguments, resolve_config
from .sitl.__main__ import add_arguments as add_sitl_arguments

# Arguments that name files or folders: made absolute against the user's working directory before
# any command runs, so a child process (the SITL of `twdrone sim`) or a later chdir sees the same.
PATH_ARGUMENTS = ("out", "truth", "log", "repair", "scenarios")

DESCRIPTION = """\
twdrone flies a two-wheeled drone, one that drives on the ground and flies over
what it cannot drive around, with an MPPI controller. It runs on a companion
computer and talks MAVLink to the autopilot. A simulated vehicle (SITL) comes
with it, so every command can be tried without hardware."""

EPILOG = """\
start here:
  twdrone sim                         fly the paper's scenario in the simulator
  twdrone sim --config scenarios/gap  another scenario (or a TOML file)
  twdrone check --connect URL         is a real vehicle ready to fly?
  twdrone run --connect URL           fly it (URL: udpin:0.0.0.0:14540,
                                      /dev/ttyACM0:921600, ...)

Each command has its own help: twdrone COMMAND --help. Any config value can be
set with --set KEY=VALUE (e.g. --set planner.k_aux=0). More in the README and
docs/commands.md."""

class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description and epilog as written; the commands listed one per line, without
    argparse's `{sim,sitl,...}` line above them."""

    def _format_action(self, action):
        text = super()._format_action(action)
        if isinstance(action, argparse._SubParsersAction):
            text = text.split("\n", 1)[1]
        return text


def _seconds(text: str) -> float:
    """A --duration: a finite number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0 (got {text!r})")
    return value


def _add_live_argument(p):
    p.add_argument("--live", default=None, metavar="HOST:PORT",
                   help="serve the run live to Foxglove (WebSocket) on HOST:PORT, e.g. 127.0.0.1:8765 "
                        "(needs the extra: pip install 'twdrone-mav[live]')")


def _add_run_output_arguments(p):
    """sim's and run's shared flags: where the run goes, its seed, its status line and plots."""
    p.add_argument("--out", default=None, help="output directory (default: log.dir of the config)")
    p.add_argument("--seed", type=int, default=None, help="planner seed (default: planner.seed)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--no-plots", action="store_true", help="skip writing the PNG figures")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twdrone", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=_HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")

    def command(name, help):
        return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".")

    p = command("sim", "fly a scenario against the bundled simulator (SITL) over MAVLink")
    add_config_arguments(p)
    _add_run_output_arguments(p)
    p.add_argument("--realtime", action="store_true", help="wall-clock SITL instead of lockstep")
    _add_live_argument(p)

    p = command("sitl", "run the simulated vehicle alone, as a MAVLink autopilot")
    add_sitl_arguments(p)

    p = command("run", "fly a vehicle: the controller against any MAVLink autopilot")
    add_config_arguments(p)
    p.add_argument("--connect", required=True, help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/tty*:BAUD")
    _add_run_output_arguments(p)
    p.add_argument("--duration", type=_seconds, default=None, metavar="S",
                   help="seconds of control cycles (default: scenario.duration of the config); 0: "
                        "until stopped (Ctrl-C, SIGTERM), the battery ends it or the pilot takes over")
    p.add_argument("--wait-vehicle", type=float, default=None, metavar="S",
                   help="wait up to S s (0: for ever) for the serial device to appear and the vehicle's "
                        "HEARTBEAT, saying what is missing every 30 s (a companion that boots first)")
    _add_live_argument(p)

    p = command("check", "preflight report of a vehicle: \"ready\" (exit 0) or what is not")
    add_config_arguments(p)
    p.add_argument("--connect", required=True, help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/tty*:BAUD")
    p.add_argument("--window", type=float, default=1.0, metavar="S",
                   help="seconds of telemetry counted for the rates (default 1)")

    p = command("goal", "send a running companion a goal (world frame, z up)")
    p.add_argument("x", type=float)
    p.add_argument("y", type=float)
    p.add_argument("z", type=float)
    p.add_argument("--connect", required=True,
                   help="a link that reaches the companion: udpout:HOST:PORT, udpin:..., tcp:..., serial")
    p.add_argument("--system-id", type=int, default=1, help="the companion's system id (link.system_id)")
    p.add_argument("--component-id", type=int, default=191,
                   help="the companion's component id (link.component_id)")
    p.add_argument("--source-system", type=int, default=255, help="our system id (255: a GCS)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="seconds to wait for the companion to report the goal")

    p = command("replay", "re-run the planner on a logged run; repair a truncated log")
    p.add_argument("log", help="an MCAP log written by twdrone sim/run, or its run folder (every segment)")
    p.add_argument("--check", action="store_true", help="exit non-zero unless every command matches bit for bit")
    p.add_argument("--repair", default=None, metavar="OUT.mcap", help="write a repaired copy of a truncated log")

    p = command("plot", "the paper's figures from a log, as PNG")
    p.add_argument("log", help="a twdrone MCAP log or run folder, or a PX4 ULog, ArduPilot DataFlash .bin "
                                "or MAVLink .tlog")
    add_config_arguments(p)   # for an autopilot's log only (an MCAP log carries its config)
    p.add_argument("--out", default=None, help="output directory (default: beside the log)")

    p = command("bench", "time the planner over a grid of K and T")
    p.add_argument("--json", action="store_true", help="print a JSON list of rows")
    p.add_argument("--repeats", type=int, default=30, help="timed planning steps per grid point")
    p.add_argument("--quick", action="store_true", help="a small grid (for smoke tests)")
    p.add_argument("--threads", type=int, default=0, help="numba threads (planner.threads; 0 = every core)")
    p.add_argument("--precision", choices=("float64", "float32"), default="float64",
                   help="the rollout lanes' float type (planner.precision)")
    p.add_argument("--sensing", action="store_true",
                   help="K=1500 T=100 without a map, with a sensed map, with the map and movers")

    p = command("sweep", "scenarios x variants x seeds, one JSON row per run")
    from .tools.sweep import add_arguments
    add_arguments(p)

    p = command("courses", "write N certified, generated courses (TOML scenarios)")
    from .tools.courses import add_arguments as add_courses_arguments
    add_courses_arguments(p)

    p = command("service", "a companion computer that boots into the controller")
    from .tools.service import add_arguments as add_service_arguments
    add_service_arguments(p)

    p = command("identify", "fit k_eta, k_eta_dot, thrust_scale, delay_s to a log")
    p.add_argument("log", help="a twdrone MCAP log, or a PX4 ULog, ArduPilot DataFlash .bin or MAVLink .tlog "
                                "(chosen by content)")
    add_config_arguments(p)   # for an autopilot's log only (an MCAP log carries its config)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of TOML")
    return parser


def resolve_paths(args) -> None:
    """Make every path on the command line absolute (against the working directory), in place;
    --config becomes the file it names (a path, or a bundled config's name)."""
    if isinstance(getattr(args, "config", None), list):  # sweep: --config repeatable
        args.config = [str(resolve_config(c)) for c in args.config]
    elif hasattr(args, "config"):
        args.config = str(resolve_config(args.config))
    for name in PATH_ARGUMENTS:
        value = getattr(args, name, None)
        if value:
            setattr(args, name, os.path.abspath(os.path.expanduser(value)))
    if getattr(args, "out", None):
        check_output(args.out, folder=True, flag="--out")
    if getattr(args, "repair", None):
        check_output(args.repair, folder=False, flag="--repair")
    if getattr(args, "truth", None):
        check_output(args.truth, folder=False, flag="--truth")


def check_output(path: str, *, folder: bool, flag: str) -> None:
    """Before any work starts: an output folder (folder: made here if missing) or file this
    command can write; PathError naming the path and the fix otherwise."""
    p = Path(path)
    if folder and p.exists() and not p.is_dir():
        raise PathError(f"{flag} {p} is a file, not a folder: name a folder (it is made if missing)")
    if not folder and p.is_dir():
        raise PathError(f"{flag} {p} is a folder: name a file in it")
    where = p if folder else p.parent
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PathError(f"{flag} {p}: cannot make {exc.filename or where} ({exc.strerror}): "
                        f"name another path") from None
    if not os.access(where, os.W_OK | os.X_OK):
        raise PathError(f"{flag} {p}: {where} is not writable by this user: name a path you may "
                        f"write, or fix its permissions")


def main(argv=None) -> int:
    log_to_stderr()   # before anything runs: what the library says prints as it always did
    args = build_parser().parse_args(argv)
    try:
        resolve_paths(args)
        if args.command == "sim":
            from .tools.sim import main_sim
            return main_sim(args)
        if args.command == "sitl":
            from .sitl.__main__ import main_sitl
            return main_sitl(args)
        if args.command == "run":
            from .control.session import main_run
            return main_run(args)
        if args.command == "check":
            from .tools.check import main_check
            return main_check(args)
        if args.command == "goal":
            from .tools.goal import main_goal
            return main_goal(args)
        if args.command == "replay":
            from .tools.replay import main_replay
            return main_replay(args)
        if args.command == "plot":
            from .tools.plot import main_plot
            return main_plot(args)
        if args.command == "bench":
            from .tools.bench import main_bench
            return main_bench(args)
        if args.command == "sweep":
            from .tools.sweep import main_sweep
            return main_sweep(args)
        if args.command == "courses":
            from .tools.courses import main_courses
            return main_courses(args)
        if args.command == "service":
            from .tools.service import main_service
            return main_service(args)
        if args.command == "identify":
            from .tools.identify import main_identify
            return main_identify(args)
    except ConfigError as exc:
        print(f"ConfigError: {exc}", file=sys.stderr)
        return 2 if args.command == "check" else 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a clean one-line error for the project's own error types
        from .errors import LinkError, LinkTimeout, TwdroneError
        if isinstance(exc, TwdroneError):
            print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
            return 2 if args.command == "check" and type(exc) is not LinkTimeout and isinstance(exc, LinkError) else 1
        raise
    return 2


if __name__ == "__main__":
    sys.exit(main())
