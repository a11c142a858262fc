"""One folder per run, its log in segments, and a size cap over them: what keeps a companion's
SD card from filling.

A run's log is one MCAP file, log.mcap, or with log.segment_s / log.segment_mb (and at each
new leg of a mission) a series: log.mcap, log.0002.mcap, log.0003.mcap ... each a complete file
with its own metadata (evidence/writer.py). ``segments(folder)`` lists them in order.

`log.dir` may end in a part with "{time}" (e.g. "/var/lib/twdrone/runs/{time}"): each run then
gets a new folder named by its start time (local, %Y%m%d-%H%M%S; "-2", "-3" ... when two runs
start in the same second). With `log.keep_mb` > 0, before a run starts, the oldest of the
earlier run folders beside it are deleted until those that stay total at most keep_mb. Only
folders whose name the template produces and that hold a run's files (log.mcap or
summary.json) are ever deleted, never one holding a record of autopilot changes left unrestored
(control/param_journal.py); the newest earlier run is always kept. During a run, at each new segment,
``prune_segments`` deletes the oldest segments of the finished runs (never the current run's)
until all of them total at most keep_mb. The writer never stops the loop when the disk fills:
it counts what it could not write (evidence/writer.py).
"""
from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

from ..errors import LogError

TIME_FORMAT = "%Y%m%d-%H%M%S"
FIRST_SEGMENT = "log.mcap"
RUN_FILES = (FIRST_SEGMENT, "summary.json")
_SEGMENT = re.compile(r"log(?:\.(\d{4,}))?\.mcap$")


def segment_path(folder, index: int) -> Path:
    """The file of a run's segment ``index`` (1: log.mcap, then log.0002.mcap ...)."""
    return Path(folder) / (FIRST_SEGMENT if index == 1 else f"log.{index:04d}.mcap")


def segment_index(name: str) -> int | None:
    """The segment number of a file name (log.mcap: 1), or None for another file."""
    m = _SEGMENT.match(name)
    return None if m is None else int(m.group(1) or 1)


def segments(path) -> list[str]:
    """The MCAP files of a log: a run folder's segments in order, or the one file named. LogError
    for a folder with none."""
    path = os.fspath(path)
    if not os.path.isdir(path):
        return [path]
    found = sorted((i, name) for name in os.listdir(path)
                   if (i := segment_index(name)) is not None and os.path.isfile(os.path.join(path, name)))
    if not found:
        raise LogError(f"{path}: a folder with no twdrone log in it (log.mcap, log.0002.mcap ...)")
    return [os.path.join(path, name) for _, name in found]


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


def _earlier_runs(template: str, keep_mb: float, current: Path | None = None) -> list[Path]:
    """The finished run folders of `template` that may be pruned, oldest first."""
    if keep_mb <= 0 or "{time}" not in template:
        return []
    parent = Path(os.path.dirname(template) or ".")
    if not parent.is_dir():
        return []
    pattern = _pattern(template)
    runs = [p for p in parent.iterdir()
            if p.is_dir() and not p.is_symlink() and pattern.match(p.name) and p.resolve() != current
            and any((p / f).exists() for f in RUN_FILES)
            and not (p / "autopilot_changes.json").exists()]   # its record of what to restore
    runs.sort(key=lambda p: (p.stat().st_mtime, p.name))
    return runs


def prune_runs(template: str, keep_mb: float, report=print) -> list[Path]:
    """Delete the oldest earlier run folders of `template` until the rest total <= keep_mb;
    returns the deleted folders (each reported)."""
    runs = _earlier_runs(template, keep_mb)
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


def _segment_files(folder: Path) -> list[Path]:
    try:
        return [Path(f) for f in segments(folder)]
    except LogError:   # a run with a summary and no log left
        return []


def prune_segments(template: str, keep_mb: float, current, report=print) -> list[Path]:
    """During a run: delete the oldest segments of the finished runs of `template` until every
    run folder, the current one's included, totals <= keep_mb; a run whose last segment goes is
    deleted whole. The current run's segments are never deleted: that it alone passes the cap
    is reported. Returns the deleted files and folders."""
    current = Path(current).resolve()
    runs = _earlier_runs(template, keep_mb, current)
    if not runs:
        return []
    total = sum(_size(p) for p in runs) + _size(current)
    cap = keep_mb * 1e6
    deleted = []
    for run in runs:
        for f in _segment_files(run):
            if total <= cap:
                return deleted
            size = f.stat().st_size
            f.unlink(missing_ok=True)
            total -= size
            deleted.append(f)
            report(f"twdrone: log.keep_mb = {keep_mb:g}: deleted {f} ({size / 1e6:.1f} MB) of a finished run")
        if total > cap:   # none of its log is left: its summary and figures go with the folder
            rest = _size(run)
            shutil.rmtree(run, ignore_errors=True)
            total -= rest
            deleted.append(run)
            report(f"twdrone: log.keep_mb = {keep_mb:g}: deleted the finished run {run}, its log gone")
    if total > cap:
        report(f"twdrone: log.keep_mb = {keep_mb:g}: the current run's log alone is "
               f"{total / 1e6:.1f} MB; its segments are never deleted")
    return deleted


def new_run_folder(out, cfg, report=print) -> Path:
    """The run's output folder: `out` (--out) as given, else log.dir's next run folder, after
    pruning the old ones to log.keep_mb."""
    if out:
        return Path(out)
    prune_runs(cfg.log.dir, cfg.log.keep_mb, report)
    return run_folder(cfg.log.dir)
