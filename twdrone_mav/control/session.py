"""One controller run against one vehicle: config, output folder, log, link, loop, summary.

Shared by `twdrone sim` (the bundled SITL, whose ground truth makes the summary) and
`twdrone run` (any vehicle; the summary then comes from the vehicle's own telemetry).
SIGINT/SIGTERM end the loop at the next cycle; the vehicle is landed and disarmed where the
run asks for it and the log is always closed.
"""
from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from .. import __version__
from ..errors import GuideRefused, LinkError, TwdroneError, VehicleRefused
from ..evidence.live import LiveView
from ..evidence.run_folders import FIRST_SEGMENT, new_run_folder, prune_segments
from ..evidence.writer import McapLogger
from ..evidence.record import CycleRecord
from ..link.arrival import open_when_present
from ..link.connection import Link
from ..link.depth_source import UdpDepthSource
from ..settings import load_config
from . import preflight
from .param_journal import Journal
from .loop import CompanionLoop, LoopResult
from .summary import RunTally, make_summary

log = logging.getLogger(__name__)


def main_run(args) -> int:
    """`twdrone run --connect URL`: the loop against any vehicle (real time). The summary is
    printed as soon as the run has ended; the figures are drawn from the log after it."""
    summary, out = run_session(args, connect=args.connect, lockstep=False, preflight=True,
                               write_figures=False)
    print_summary(summary, out)
    if not getattr(args, "no_plots", False) and summary.get("cycles"):
        figures = draw_figures(out, load_run_config(args, args.connect))
        log.info("twdrone: %d figures in %s", len(figures), out)
    return exit_code(summary)


def draw_figures(out: Path, cfg) -> list:
    """The run's figures, drawn from its log (the run and its link are closed by then)."""
    from ..evidence.plots import write_plots
    from ..evidence.reader import iter_cycles
    return write_plots(iter_cycles(out), cfg, out)   # every segment, read once, decimated


def exit_code(summary: dict) -> int:
    """0: the run completed, whatever its outcome (also when stopped by Ctrl-C: summary.json says
    how); 1: the companion refused to arm (e.g. a flat battery), so nothing was flown."""
    return 1 if str(summary.get("stopped_by") or "").startswith("refused") else 0


def load_run_config(args, connect: str | None = None, extra=()):
    """The run's config: the file, --set, --seed, then extra (`twdrone sim`'s wiring)."""
    overrides = [*args.overrides, *extra]
    if getattr(args, "seed", None) is not None:
        overrides.append(f"planner.seed={args.seed}")
    if connect:
        overrides.append(f'link.connection="{connect}"')
    return load_config(args.config, overrides)


def run_session(args, connect: str, lockstep: bool, cfg=None, truth_reader=None,
                land_at_end: bool = True, write_figures: bool = True,
                out: Path | None = None, preflight: bool = False,
                depth=None) -> tuple[dict, Path]:
    """Run the loop; returns (summary, out_dir). truth_reader() -> the SITL's truth dict or None.
    out: the output folder (default --out, else the config's log.dir). The summary comes from
    the cycle records as the loop makes them (summary.RunTally), not from the log, which may
    have dropped some. preflight: run preflight.py's checks before arming (`twdrone run`).
    depth: an open depth source (`twdrone sim`'s); else the one [sensing.depth] names."""
    cfg = cfg or load_run_config(args, connect)
    depth = depth if depth is not None else depth_source(cfg)   # first: a missing camera is said
    # the live view's address is checked before anything starts; it is served from link.open() on
    live = LiveView(args.live, cfg) if getattr(args, "live", None) else None
    out = new_run_folder(out or getattr(args, "out", None), cfg).resolve()
    out.mkdir(parents=True, exist_ok=True)
    logger = McapLogger.from_config(out / FIRST_SEGMENT, cfg, {
        "command": " ".join(sys.argv), "lockstep": lockstep, "connect": connect,
        "seed": cfg.planner.seed, "started": time.strftime("%Y-%m-%dT%H:%M:%S")},
        on_segment=_pruning(cfg, out)).start()
    on_raw = logger.log_mavlink if cfg.log.raw_mavlink else None
    link = Link(cfg.link, cfg.vehicle, on_raw=on_raw)
    link.params.journal = Journal(out, cfg.link.connection, cfg.link.system_id).write
    if depth is not None:
        link.attach_depth(depth)   # its frames come with the ring's; closed with the link
    status = None if getattr(args, "quiet", False) else StatusLine()
    tally = RunTally(cfg)
    publish = (lambda record: live.publish(record.to_dict())) if live is not None else None
    loop = CompanionLoop(cfg, link, lockstep=lockstep, logger=logger,
                         status=per_cycle(status, tally.add, publish),
                         duration=getattr(args, "duration", None), land_at_end=land_at_end,
                         preflight=_preflight(cfg) if preflight else None)
    refused = loop.refusal()
    if refused is not None:   # before the link opens: nothing is sent, the vehicle never arms
        link.close()
        log_stats = logger.close()
        summary = refused_summary(cfg, loop.guide, log_stats)
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
        raise GuideRefused(f"the scenario's goal {list(cfg.scenario.goal)} is refused, not flown: "
                           f"{refused} (planner.guide_range = {cfg.planner.guide_range:g} m); "
                           f"{out / 'summary.json'} says so")
    stopping = threading.Event()

    def stop(*_):
        stopping.set()
        loop.stop()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    failure = None
    try:
        if live is not None:
            live.start()
            log.info("live view: %s (in Foxglove: Open connection, Foxglove WebSocket)", live.url)
        wait = getattr(args, "wait_vehicle", None)
        if wait is None:
            link.open()
            result = loop.run()
        elif open_when_present(link, wait, stopping.is_set, log.info):
            result = loop.run()
        else:   # stopped before any vehicle came: nothing was sent
            result = LoopResult(guide=loop.guide, stopped_by="stopped while waiting for the vehicle")
    except TwdroneError as exc:   # raised after the summary is written: it says how the run ended
        failure = exc
        result = loop.result or LoopResult(guide=loop.guide)
        if isinstance(exc, VehicleRefused) and not tally.cycles:
            # the preflight, a parameter or the vehicle's own pre-arm check said no: nothing flown
            link.send_statustext(f"twdrone: refused to arm: {exc}", warning=True)
            result.stopped_by = f"refused to arm: {exc}"
        else:
            result.stopped_by = f"{type(exc).__name__}: {exc}"
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if status is not None:
            status.close()
        link_counters = link.counters()
        link.close()  # first: no traffic reaches the tap of a closed logger
        log_stats = logger.close()
        live_stats = live.close() if live is not None else None
    truth = truth_reader() if truth_reader else None
    summary = make_summary(cfg, tally, result, truth, log_stats, link_counters, live_stats)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if failure is not None:   # the CLI's line (exit 1), summary.json written
        raise failure
    if write_figures and summary.get("cycles"):
        summary["plots"] = draw_figures(out, cfg)
    return summary, out


def _pruning(cfg, out: Path):
    """log.keep_mb during the run: at each new segment, the finished runs' oldest segments go
    (run_folders.prune_segments, on the writer's thread), or None."""
    if cfg.log.keep_mb <= 0 or "{time}" not in cfg.log.dir:
        return None
    return lambda closed: prune_segments(cfg.log.dir, cfg.log.keep_mb, out,
                                         lambda line: log.warning("%s", line))


def depth_source(cfg):
    """[sensing.depth]'s source, started (link/depth_source.py); None when it is "none" or
    sensing is off (then a source set is said: nothing would read it)."""
    d = cfg.sensing.depth
    if d.source != "none" and not cfg.sensing.enabled:
        log.warning("twdrone: sensing.depth.source = %r, but sensing.enabled is false: the "
                    "depth camera is not read", d.source)
    if not cfg.sensing.enabled or d.source == "none":
        return None
    if d.source == "realsense":
        from ..link.realsense import RealSenseDepth   # the `realsense` extra: only then
        return RealSenseDepth(d).start()
    return udp_depth_source(d.address, d.port)


def udp_depth_source(address: str, port: int):
    """The SITL's camera's frames, listened for on udp address:port (0: a free port), started."""
    try:
        return UdpDepthSource(address, port).start()
    except OSError as exc:
        raise LinkError(f"sensing.depth: cannot listen on udp {address}:{port} for the depth "
                        f"frames: {exc}") from None


def _preflight(cfg):
    """The loop's check before arming: `twdrone check`'s, its WARN lines on stderr."""
    return lambda link: preflight.require_ready(
        link, cfg, report=lambda line: log.info("twdrone: preflight %s", line))


def refused_summary(cfg, guide: dict, log_stats) -> dict:
    """summary.json of a run refused before arming (docs/design.md 4): why, and nothing flown."""
    return {"refused": guide["reason"], "guide": guide, "reached_goal": False, "cycles": 0,
            "goal": [float(c) for c in cfg.scenario.goal], "stopped_by": "refused",
            "seed": cfg.planner.seed, "log": {k: log_stats.get(k) for k in ("path", "cycles_written")},
            "version": __version__, "config": cfg.to_dict()}


def per_cycle(*hooks):
    """One callable for the loop's per-cycle hook that calls each of hooks (None: skipped)."""
    hooks = [h for h in hooks if h is not None]

    def call(record):
        for hook in hooks:
            hook(record)
    return call


def print_summary(summary: dict, out: Path, file=sys.stdout):
    estimated = bool(summary.get("estimated"))
    rows = [
        *([("source", "vehicle telemetry: collisions to flight / ground are estimates from the "
                      "planner's states, once per cycle")]
          if estimated else []),
        *([("goal", "(" + ", ".join(f"{c:.2f}" for c in summary["goal"]) + ") since "
                    f"{summary['goal_changes']} change(s) at run time")]
          if summary.get("goal_changes") else []),
        ("reached goal", summary["reached_goal"]),
        ("final distance", f"{summary['final_distance_m']:.3f} m" if summary["final_distance_m"] is not None else "-"),
        ("collisions", summary["collisions"]),
        *([("CRASHED", summary["crashed"])] if summary.get("crashed") else []),
        ("min clearance", ", ".join(f"{c:+.3f}" for c in summary["min_clearance_m"])
         if summary["min_clearance_m"] else "-"),
        ("max altitude", f"{summary['max_altitude_m']:.3f} m" if summary["max_altitude_m"] is not None else "-"),
        ("flight / ground", f"{summary['flight_time_s']:.2f} s / {summary['ground_time_s']:.2f} s"
         if summary["flight_time_s"] is not None else "-"),
        ("cycles (overruns)", f"{summary['cycles']} ({summary['overruns']})"),
        ("plan ms p50/p99/max", "{p50:.2f} / {p99:.2f} / {max:.2f}".format(**summary["plan_ms"])),
        *([("real time", _realtime_line(summary))] if summary.get("realtime") else []),
        ("ESS p50 / min", "{p50:.0f} / {min:.0f}".format(**summary["ess"])
         if summary["ess"]["p50"] is not None else "-"),
        ("roughness df / dtheta", "{rms_df_N:.2f} N / {rms_dtheta_rad:.3f} rad per cycle".format(
            **summary["roughness"])),
        ("energy vs hover", f"{summary['energy_vs_hover']:.3f}"),
        *([("fence", "; ".join(summary["fence"]["sources"]))] if summary.get("fence") else []),
        *([("sensing", _sensing_line(summary["sensing"]))] if summary.get("sensing") else []),
        ("stopped by", summary["stopped_by"]),
        *([("stop problems", " | ".join(summary["stop"]["problems"]))]
          if summary.get("stop") and summary["stop"]["problems"] else []),
        ("output", str(Path(out).resolve())),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}", file=file)


def _sensing_line(s: dict) -> str:
    """summary.json `sensing` in one line: what the map took, and the guide's rebuilds on it
    (each failure's reason: a rebuild that found no way is not silent)."""
    mean = s.get("update_ms_mean")
    parts = [f"{s['frames']} frames, {s['points']} points",
             f"map update {mean:.2f} / {s['update_ms_max']:.2f} ms mean / max" if mean is not None
             else "no map update"]
    if "replans" in s:
        failures = s.get("replan_failures") or {}
        parts.append(f"rebuilds {s['replans']} of {s['replans_asked']} asked"
                     + (f", {s['replans_through_unseen']} through unseen space"
                        if s.get("replans_through_unseen") else "")
                     + (" (no way: " + ", ".join(f"{why} x{n}" for why, n in failures.items()) + ")"
                        if failures else ""))
    if s.get("movers_max"):
        parts.append(f"movers at most {s['movers_max']}")
    return "; ".join(parts)


def _realtime_line(summary: dict) -> str:
    """Samples scored against K and the calibration's fit, overruns, wake-up lateness, priority."""
    rt, used = summary["realtime"], summary.get("samples_used") or {}
    cal, pri = rt.get("calibration") or {}, rt.get("priority") or {}
    jitter = summary.get("loop_jitter_ms") or {}
    parts = [f"samples p50 {used.get('p50', 0):.0f} of K {used.get('K', '-')}"
             + (f" (calibration: {cal['samples_fit']} fit)" if cal else ""),
             f"overruns {100 * (rt.get('overrun_fraction') or 0):.1f} %"
             + (f" ({rt['deadlines_skipped']} deadlines skipped)" if rt.get("deadlines_skipped") else "")]
    if jitter:
        parts.append(f"woke late p99 {jitter['p99']:.2f} ms")
    parts.append(f"nice {pri.get('nice')}" + (f", SCHED_FIFO {pri['fifo']}" if pri.get("fifo") else "")
                 + (" (refused)" if pri.get("refused") or pri.get("fifo_refused") else ""))
    return ", ".join(parts)


class StatusLine:
    """A live status on stderr (sim time, mode, position, planning ms): one line redrawn ~4 Hz on a
    terminal, a line every 2 s otherwise."""

    def __init__(self, period: float = 0.25):
        self.tty = sys.stderr.isatty()
        self.period = period if self.tty else 2.0  # a log file gets a line every 2 s
        self.next = 0.0
        self.overruns = 0

    def __call__(self, record: CycleRecord):
        self.overruns += record.planner is not None and record.planner.overrun
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.period
        pos = "(" + ", ".join("-" if v is None else f"{v:+.2f}" for v in record.state.xi) + ")"
        ms = record.planner.plan_ms if record.planner is not None else float("nan")
        t = record.t_sim if record.t_sim is not None else float("nan")
        # real time: how many samples it scored and how many cycles overran so far
        scored = (f"  {record.planner.samples_used} samples  overruns {self.overruns}"
                  if record.timing is not None else "")
        line = (f"t={t:6.2f}s  {record.mode or record.safety:<9} xi={pos}  "
                f"plan {ms:5.2f} ms  cycle {record.cycle}{scored}")
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self):
        if self.tty:
            print(file=sys.stderr)
