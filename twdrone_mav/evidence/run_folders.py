"""One folder per run, and a size cap over them: what keeps a companion's SD card from filling.

`log.dir` may end in a part with "{time}" (e.g. "/var/lib/twdrone/runs/{time}"): each run then
gets a new folder named by its start time (local, %Y%m%d-%H%M%S; "-2", "-3" ... when two runs
start in the same second). With `log.keep_mb` > 0, before a run starts, the oldest of the
earlier run folders beside it are deleted until those that stay total at most keep_mb. Only
folders whose name the template produces and that hold a run's files (log.mcap or
summary.json) are ever deleted, never one holding a record of autopilot changes left unrestored
(control/param_journal.py); the newest earlier run is always kept. During a run the writer
never stops the loop when the disk fills: it counts what it could not write (evidence/writer.py).
"""
from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

TIME_FORMAT = "%Y%m%d-%H%M%S"
RUN_FILES = ("log.mcap", "summary.json")


def run_folder(template: str, now: float | None = None) -> Path:
    """The folder of a new run: the template itself, or with {time} filled in (a free name)."""
    if "{time}" not in template:
        return Path(template)
    stamp = time.strftime(TIME_FORMAT, time.localtime(time.time() if now is None else now))
    path = Path(template.replace("{time}", stamp))
    n = 2
    while path.exists():
        path = Path(template.replace("{time}", f"{stamp}-{n}"))
        n += 1
    return path


def _pattern(template: str) -> re.Pattern:
    name = os.path.basename(template)
    head, _, tail = name.partition("{time}")
    return re.compile(re.escape(head) + r"\d{8}-\d{6}(-\d+)?" + re.escape(tail) + "$")


def _size(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file() and not f.is_symlink())


def prune_runs(template: str, keep_mb: float, report=print) -> list[Path]:
    """Delete the oldest earlier run folders of `template` until the rest total <= keep_mb;
    returns the deleted folders (each reported)."""
    if keep_mb <= 0 or "{time}" not in template:
        return []
    parent = Path(os.path.dirname(template) or ".")
    if not parent.is_dir():
        return []
    pattern = _pattern(template)
    runs = [p for p in parent.iterdir()
            if p.is_dir() and not p.is_symlink() and pattern.match(p.name)
            and any((p / f).exists() for f in RUN_FILES)
            and not (p / "autopilot_changes.json").exists()]   # its record of what to restore
    runs.sort(key=lambda p: (p.stat().st_mtime, p.name))
    sizes = {p: _size(p) for p in runs}
    total = sum(sizes.values())
    cap = keep_mb * 1e6
    deleted = []
    for p in runs[:-1]:   # the newest earlier run always stays
        if total <= cap:
            break
        shutil.rmtree(p, ignore_errors=True)
        total -= sizes[p]
        deleted.append(p)
        report(f"twdrone: log.keep_mb = {keep_mb:g}: deleted the old run {p} ({sizes[p] / 1e6:.1f} MB)")
    return deleted


def new_run_folder(out, cfg, report=print) -> Path:
    """The run's output folder: `out` (--out) as given, else log.dir's next run folder, after
    pruning the old ones to log.keep_mb."""
    if out:
        return Path(out)
    prune_runs(cfg.log.dir, cfg.log.keep_mb, report)
    return run_folder(cfg.log.dir)
