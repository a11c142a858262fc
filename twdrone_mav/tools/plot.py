"""`twdrone plot LOG [--out DIR]`: the paper's figures (evidence/plots.py) of a twdrone log, a run
folder (all its segments, in order) or an autopilot's log read against --config."""
from __future__ import annotations

import os

from ..evidence.plots import write_plots


def main_plot(args) -> int:
    """``twdrone plot LOG [--out DIR]``: writes the figures beside the log (or in DIR). LOG: a
    twdrone MCAP log, or an autopilot's (ULog, DataFlash, tlog), read against --config."""
    from ..evidence.autopilot_logs import read_autopilot_log, records as autopilot_records, sniff
    from ..evidence.reader import iter_cycles, read_config

    if sniff(args.log) == "mcap":   # a file, or a run folder: all its segments
        records = iter_cycles(args.log)
        config = read_config(args.log)
    else:
        from ..settings import load_config, to_plain
        cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", ()))
        records = autopilot_records(read_autopilot_log(args.log), cfg.planner.dt, cfg.vehicle.thrust_max)
        config = {"vehicle": to_plain(cfg.vehicle), "scenario": {"obstacles": []}}
    out = args.out or (args.log if os.path.isdir(args.log) else os.path.dirname(os.path.abspath(args.log)))
    for path in write_plots(records, config, out):
        print(path)
    return 0
