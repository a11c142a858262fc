"""The MCAP log writer: one run's cycles and MAVLink traffic, written off the control loop.

The control thread only appends to a bounded queue; a writer thread encodes and writes (topics,
schemas and metadata: schema.py). Durability: the writer ends the open chunk and flushes the file
at least every ``flush_interval`` s, so a writer killed outright (kill -9, power kept) loses at
most the last interval; reader.py and repair.py read such a file up to its last complete record.

Segments: on ``segment_s`` / ``segment_mb`` or ``roll()`` (a new leg) the writer ends the file
before the next cycle record and goes on in the next, a complete MCAP file with the run's
metadata (docs/logging.md, "Segments"): a long run's files stay small, and the writer's index.
"""
from __future__ import annotations

import base64
import json
import logging
import math
import os
import platform
import threading
import time
from collections import deque
from importlib import metadata as _pkg_metadata

from mcap.writer import CompressionType, Writer

from .. import __version__
from . import foxglove as fg, foxglove_sensing
from ..errors import LogError
from ..model.obstacles import inflation as obstacle_inflation
from .encoding import encode_json, plain, t_ns
from .record import CYCLE_TOPIC
from .run_folders import segment_path
from .schema import (CYCLE_SCHEMA, CYCLE_SCHEMA_NAME, FOXGLOVE_TOPICS, MAVLINK_SCHEMA,
                     MAVLINK_SCHEMA_NAME, MAVLINK_TOPICS, PROFILE, SCENE_TOPIC)

_LOG = logging.getLogger(__name__)

_STOP = object()
POLL_INTERVAL = 0.01  # s the writer waits when the queue is empty (unless pace() wakes it)
PACE_MARGIN = 0.0005  # s before the control thread's wake-up the writer stops, beyond an item's cost
MAX_DEFER_S = 0.5     # s the writer waits for a quiet window at most; then it catches up anyway


def versions() -> dict:
    """The software that wrote a log (MCAP metadata ``twdrone.versions``)."""
    out = {"twdrone_mav": __version__, "python": platform.python_version(),
           "platform": platform.platform()}
    for pkg in ("numpy", "numba", "pymavlink", "mcap", "zstandard"):
        try:
            out[pkg] = _pkg_metadata.version(pkg)
        except _pkg_metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def mavlink_header(raw: bytes) -> dict:
    """Header fields of the MAVLink packet that ``raw`` starts with (v1 0xFE, v2 0xFD)."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return {"mavlink": 2, "seq": raw[4], "sysid": raw[5], "compid": raw[6],
                "msgid": raw[7] | raw[8] << 8 | raw[9] << 16}
    if len(raw) >= 6 and raw[0] == 0xFE:
        return {"mavlink": 1, "seq": raw[2], "sysid": raw[3], "compid": raw[4], "msgid": raw[5]}
    return {"mavlink": None, "seq": None, "sysid": None, "compid": None, "msgid": None}


def _mavlink_names() -> dict:
    try:
        from pymavlink.dialects.v20 import common
    except ImportError:  # names are a convenience for the viewer; the bytes are what matters
        return {}
    return {msgid: cls.msgname for msgid, cls in common.mavlink_map.items()}


class McapLogger:
    """Writes one twdrone run to an MCAP file from a writer thread.

    ``log_cycle`` and ``log_mavlink`` never block: they put on a bounded queue and return False
    (and count a drop) when it is full or the writer has failed. The last quarter of the queue is
    kept for cycle records, so raw MAVLink traffic is dropped first. The logger keeps the record it
    is handed: do not change it afterwards. Each of log_cycle, log_mavlink("rx"), log_mavlink("tx")
    may be called from its own thread.
    """

    def __init__(self, path, config: dict, metadata: dict | None = None, obstacles=(),
                 queue_size: int = 4096, flush_interval: float = 0.5, chunk_size: int = 262144,
                 inflation: float | None = None, segment_s: float = 0.0, segment_mb: float = 0.0,
                 on_segment=None):
        if not 0 < flush_interval <= 1.0:
            raise ValueError(f"flush_interval must be in (0, 1] s (got {flush_interval})")
        if queue_size < 2:
            raise ValueError(f"queue_size must be >= 2 (got {queue_size})")
        self.path = os.fspath(path)   # the first segment's (log.mcap)
        self._paths = [self.path]     # every segment's, in order
        self._segment_s, self._segment_bytes, self._segment_t0 = float(segment_s), float(segment_mb) * 1e6, 0.0
        self._roll_wanted: str | None = None   # a roll() taken off the queue: the next cycle rolls
        self._on_segment = on_segment  # on_segment(closed path), on the writer's thread (pruning)
        self._config = config
        self._metadata = dict(metadata or {})
        self._obstacles = list(obstacles)
        vehicle = (config or {}).get("vehicle", {})
        if inflation is None and "d" in vehicle and "l" in vehicle:
            inflation = obstacle_inflation(vehicle["d"], vehicle["l"])
        self._inflation = inflation or 0.0
        self._flush_interval = float(flush_interval)
        self._chunk_size = int(chunk_size)
        self._queue: deque = deque()  # bounded by hand: len() then append(), no locks
        self._queue_size = int(queue_size)
        self._mavlink_limit = queue_size - max(1, queue_size // 4)
        self._offered = {"cycle": 0, "rx": 0, "tx": 0}
        self._dropped = {"cycle": 0, "rx": 0, "tx": 0}
        self._written = {"cycle": 0, "rx": 0, "tx": 0}
        self._unencodable = {"cycle": 0, "rx": 0, "tx": 0}  # written by the writer thread only
        self._messages = 0
        self._queue_max = 0
        self._catch_ups = 0   # times the writer stopped waiting for a quiet window (MAX_DEFER_S)
        self._failed = self._closed = False
        self._sensing = foxglove_sensing.SensingTopics(config)   # its map mirror: fed on the writer thread
        self._error: str | None = None
        self._thread: threading.Thread | None = None
        self._file = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._names: dict = {}
        self._stats: dict | None = None
        self._t_start = 0.0
        self._quiet_until = math.inf   # monotonic: the writer may encode until then (pace)
        self._paced = threading.Event()   # set by pace(): the control thread has gone to sleep
        self._item_s = 0.0             # what encoding an item has taken lately (s)

    @classmethod
    def from_config(cls, path, cfg, metadata: dict | None = None, on_segment=None) -> "McapLogger":
        """A logger set up from a params.Config (its [log] section and scenario obstacles)."""
        return cls(path, cfg.to_dict(), metadata, cfg.scenario.obstacles,
                   queue_size=cfg.log.queue_size, flush_interval=cfg.log.flush_interval,
                   chunk_size=cfg.log.chunk_size, segment_s=cfg.log.segment_s,
                   segment_mb=cfg.log.segment_mb, on_segment=on_segment)

    # ---- control-thread side -------------------------------------------------------------
    def start(self) -> "McapLogger":
        """Open the file, write header, metadata, schemas and obstacles; start the writer thread."""
        if self._thread is not None:
            raise LogError(f"{self.path}: logger already started")
        try:
            os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
            self._file = open(self.path, "wb")
            self._t_start = time.time()
            self._open_writer("start")
        except OSError as exc:
            if self._file is not None:
                self._file.close()
            raise LogError(f"{self.path}: cannot write the log: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._run, name="twdrone-mcap-writer", daemon=True)
        self._thread.start()
        return self

    def pace(self, quiet_for: float) -> None:
        """The real-time control thread sleeps for the next quiet_for s (math.inf: no longer
        paced). The writer encodes while it sleeps and waits while it runs: an encoding is a C
        call that holds the GIL (json.dumps of a record: 0.2 ms here, 1 ms on a slow machine),
        and the control thread, woken or back from a nogil kernel, would wait for it."""
        self._quiet_until = time.monotonic() + quiet_for
        self._paced.set()

    def roll(self, why: str) -> None:
        """Start a new segment with the next cycle record (a mission's new leg); why: logged."""
        if self._thread is not None and not self._closed:   # in the queue: in order with the cycles
            self._queue.append(("roll", why))

    def log_cycle(self, record: dict) -> bool:
        """Queue one cycle record; False (counted as dropped) if the queue is full."""
        self._offered["cycle"] += 1
        return self._put("cycle", ("cycle", record))

    def log_mavlink(self, direction: str, t_wall: float, raw: bytes) -> bool:
        """Queue raw MAVLink bytes sent ("tx") or received ("rx") at t_wall; False if dropped."""
        if direction not in MAVLINK_TOPICS:
            raise ValueError(f"direction must be 'rx' or 'tx' (got {direction!r})")
        self._offered[direction] += 1
        if len(self._queue) >= self._mavlink_limit:
            self._dropped[direction] += 1
            return False
        return self._put(direction, (direction, t_wall, bytes(raw)))

    def _put(self, kind, item) -> bool:
        if self._failed or self._closed or self._thread is None or len(self._queue) >= self._queue_size:
            self._dropped[kind] += 1
            return False
        self._queue.append(item)  # atomic; with several producers the bound may be passed by one each
        return True

    def stats(self, final: bool = False) -> dict:
        """Counts so far (written counts lag behind the queue while the writer runs). ``final``:
        the queue is drained, so whatever was offered and not written counts as dropped."""
        if self._stats is not None:
            return dict(self._stats)
        size = sum(os.path.getsize(p) for p in self._paths if os.path.exists(p))
        if final:
            lost = {k: self._offered[k] - self._written[k] for k in self._offered}
        else:
            lost = {k: self._dropped[k] + self._unencodable[k] for k in self._dropped}
        return {
            "path": self.path, "segments": [os.path.basename(p) for p in self._paths],
            "written": sum(self._written.values()), "dropped": sum(lost.values()),
            "cycles_offered": self._offered["cycle"], "cycles_written": self._written["cycle"],
            "cycles_dropped": lost["cycle"],
            "mavlink_offered": self._offered["rx"] + self._offered["tx"],
            "mavlink_written": self._written["rx"] + self._written["tx"],
            "mavlink_dropped": lost["rx"] + lost["tx"],
            "unencodable": sum(self._unencodable.values()),
            "messages": self._messages, "bytes": size, "queue_max": self._queue_max,
            # times the writer stopped waiting for the control thread to sleep (MAX_DEFER_S)
            "catch_ups": self._catch_ups,
            "sensing_rows_undrawn": self._sensing.errors,   # records the drawn map could not take
            "duration_s": (time.time() - self._t_start) if self._t_start else 0.0,
            "error": self._error,
        }

    def close(self, timeout: float = 30.0) -> dict:
        """Drain the queue, write the summary and close the file; returns the stats. Drops (and
        undrawn sensing rows) are said as warnings here, and kept in the stats and the file's
        ``twdrone.stats`` metadata record."""
        if self._stats is not None:
            return dict(self._stats)
        self._closed = True
        self._quiet_until = math.inf   # drain now, paced or not
        self._paced.set()
        if self._thread is not None:
            self._queue.append(_STOP)
            self._thread.join(timeout)
            if self._thread.is_alive():
                self._error = self._error or f"writer did not finish within {timeout} s"
        stats = self.stats(final=True)
        self._stats = stats
        if stats["dropped"]:
            _LOG.warning("%s: dropped %d cycle records and %d MAVLink messages (log queue full or "
                         "writer failed)", self.path, stats["cycles_dropped"], stats["mavlink_dropped"])
        if stats["error"]:
            _LOG.warning("%s: log writer failed: %s", self.path, stats["error"])
        if stats["sensing_rows_undrawn"]:   # the records are logged whole: only the drawing lacks them
            _LOG.warning("%s: %d cycle records' sensing rows could not be drawn (/sensing/*)",
                         self.path, stats["sensing_rows_undrawn"])
        return dict(stats)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ---- writer-thread side ----------------------------------------------------------------
    def _open_writer(self, why: str):
        w = Writer(self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=f"twdrone-mav {__version__}")
        w.add_metadata("twdrone.config", {"json": json.dumps(plain(self._config or {}))})
        w.add_metadata("twdrone.versions", versions())
        w.add_metadata("twdrone.run", {str(k): v if isinstance(v, str) else json.dumps(plain(v))
                                       for k, v in self._metadata.items()})
        w.add_metadata("twdrone.segment", {"index": str(len(self._paths)), "why": why,
                                           "started": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self._segment_t0 = time.monotonic()
        schemas = {CYCLE_SCHEMA_NAME: json.dumps(CYCLE_SCHEMA).encode(),
                   MAVLINK_SCHEMA_NAME: json.dumps(MAVLINK_SCHEMA).encode()}
        for name in sorted(set(FOXGLOVE_TOPICS.values())):   # sorted: schema ids independent of PYTHONHASHSEED
            schemas[name] = fg.schema_bytes(name)
        ids = {name: w.register_schema(name, "jsonschema", data) for name, data in schemas.items()}
        topics = {CYCLE_TOPIC: CYCLE_SCHEMA_NAME, **{t: MAVLINK_SCHEMA_NAME for t in MAVLINK_TOPICS.values()},
                  **FOXGLOVE_TOPICS}
        self._channels = {t: w.register_channel(t, "json", ids[s]) for t, s in topics.items()}
        self._writer = w
        if self._obstacles:   # each segment shows the scene from its start
            t = t_ns(self._t_start if len(self._paths) == 1 else time.time())
            self._add(SCENE_TOPIC, t, fg.scene_update(self._obstacles, t, self._inflation))
        w.flush()

    def _add(self, topic: str, t: int, msg) -> None:
        data = msg if isinstance(msg, bytes) else encode_json(msg)
        self._writer.add_message(self._channels[topic], log_time=t, data=data, publish_time=t,
                                 sequence=self._messages & 0xFFFFFFFF)
        self._messages += 1

    def _run(self):
        """Take items off the queue in batches. While the control thread runs (pace) the writer
        waits for it to sleep again: woken by pace(), not by polling, since every wake-up takes
        the interpreter (a 0.5 ms poll was 0.05 of a core and 700 takings a second here)."""
        try:
            self._names = _mavlink_names()
            last_flush = time.monotonic()
            waiting_since, catching_up = None, False
            while True:
                self._paced.clear()   # before the checks: a pace() from here on ends the wait
                if self._queue and not catching_up and not self._quiet():
                    now = time.monotonic()
                    waiting_since = now if waiting_since is None else waiting_since
                    if now - waiting_since < MAX_DEFER_S:
                        self._paced.wait(MAX_DEFER_S - (now - waiting_since))
                        continue
                    # a control thread that never sleeps long enough (an overloaded machine)
                    # would starve the log until the run ends, then fill the queue: catch up
                    catching_up = True
                    self._catch_ups += 1
                waiting_since = None
                item = self._queue.popleft() if self._queue else None
                if item is _STOP:
                    break
                if item is not None:
                    self._queue_max = max(self._queue_max, len(self._queue) + 1)
                    t0 = time.thread_time()
                    self._handle(item)
                    # the item's own CPU (a preemption is not its cost: counted in wall time, one
                    # throttled item made every quiet window look too short, and the writer
                    # waited until it caught up); a slow item counts at once, then decays
                    took = time.thread_time() - t0
                    self._item_s = max(took, 0.9 * self._item_s)
                catching_up = catching_up and bool(self._queue)
                since = time.monotonic() - last_flush
                if since >= self._flush_interval and (
                        self._quiet() or catching_up or since >= self._flush_interval + MAX_DEFER_S):
                    self._writer.flush()
                    last_flush = time.monotonic()
                if item is not None:
                    time.sleep(0.0)   # give the interpreter back after every item
                else:
                    self._paced.wait(min(POLL_INTERVAL, self._flush_interval / 4))
            self._finish()
        except Exception as exc:  # the control loop must go on; the failure is in the stats
            self._failed = True
            self._error = f"{type(exc).__name__}: {exc}"
            try:
                self._file.close()
            except OSError:
                pass

    def _quiet(self) -> bool:
        """Whether one more item (at what items cost lately) ends before the control thread
        wakes (pace)."""
        return time.monotonic() + self._item_s + PACE_MARGIN <= self._quiet_until

    def _handle(self, item):
        kind = item[0]
        if kind == "roll":
            self._roll_wanted = item[1]
            return
        try:
            if kind == "cycle":
                if why := self._roll_due():
                    self._roll(why)
                self._write_cycle(item[1])
            else:
                self._write_mavlink(kind, item[1], item[2])
        except (TypeError, ValueError) as exc:  # this item cannot be encoded; the rest can
            self._unencodable[kind] += 1
            self._error = self._error or f"cannot encode a {kind} item: {exc}"
            return
        self._written[kind] += 1

    def _write_cycle(self, rec: dict):
        t_wall = rec.get("t_wall")
        t = t_ns(t_wall) if isinstance(t_wall, (int, float)) and math.isfinite(t_wall) else t_ns(time.time())
        self._add(CYCLE_TOPIC, t, rec)
        for topic, msg in self._sensing.messages(rec, t, fg.from_cycle(rec, t)):
            time.sleep(0)  # give the interpreter back between messages: at most one encoding waits
            self._add(topic, t, msg)

    def _write_mavlink(self, direction: str, t_wall: float, raw: bytes):
        head = mavlink_header(raw)
        msg = {"t_wall": t_wall, "data": base64.b64encode(raw).decode("ascii"), "len": len(raw),
               **head, "name": self._names.get(head["msgid"])}
        self._add(MAVLINK_TOPICS[direction], t_ns(t_wall), msg)

    def _roll_due(self) -> str | None:
        """Why the next cycle starts a new segment (roll(), segment_s, segment_mb), or None."""
        why, self._roll_wanted = self._roll_wanted, None
        if why is None and self._segment_s and time.monotonic() - self._segment_t0 >= self._segment_s:
            why = f"log.segment_s = {self._segment_s:g}"
        if why is None and self._segment_bytes and self._file.tell() >= self._segment_bytes:
            why = f"log.segment_mb = {self._segment_bytes / 1e6:g}"
        return why

    def _roll(self, why: str):
        """End this segment as a complete file, go on in the next (failing: as any write fails)."""
        self._finish(final=False)
        path = os.fspath(segment_path(os.path.dirname(self.path), len(self._paths) + 1))
        self._file = open(path, "wb")
        self._paths.append(path)
        self._open_writer(why)
        if self._on_segment is not None:
            try:
                self._on_segment(self._paths[-2])   # the one just closed
            except Exception as exc:   # pruning old runs must not end the log
                _LOG.warning("%s: after a new log segment: %s: %s", path, type(exc).__name__, exc)

    def _finish(self, final: bool = True):
        stats = self.stats(final=final)
        keep = ("cycles_offered", "cycles_written", "cycles_dropped", "mavlink_offered", "mavlink_written",
                "mavlink_dropped", "unencodable", "messages", "queue_max", "sensing_rows_undrawn")
        self._writer.add_metadata("twdrone.stats", {k: str(stats[k]) for k in keep})
        self._writer.finish()
        self._file.close()
