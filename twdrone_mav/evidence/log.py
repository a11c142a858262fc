"""The MCAP log: a writer thread off the control loop, and recovery of logs cut short.

Topics (every message JSON-encoded, ``message_encoding = "json"``, ``schema encoding = "jsonschema"``):

    /twdrone/cycle    twdrone.Cycle            one record per control cycle (record.py), as given
    /mavlink/rx       twdrone.MavlinkRaw       raw MAVLink bytes received, base64 in ``data``
    /mavlink/tx       twdrone.MavlinkRaw       raw MAVLink bytes sent
    /scene/obstacles  foxglove.SceneUpdate     the obstacles (once, at start)
    /tf               foxglove.FrameTransform  world -> base_link, every cycle
    /vehicle/pose     foxglove.PoseInFrame     the state the planner saw, every cycle
    /reference/pose   foxglove.PoseInFrame     the reference xi_d, every cycle
    /planner/path     foxglove.PosesInFrame    the optimal trajectory (record["plan"]["positions"])

Time: every message's log_time and publish_time is its ``t_wall`` (time.time() of the cycle, or
of the MAVLink send/receive) in integer nanoseconds, and the Foxglove messages carry the same
stamp, so the raw traffic and the cycles share one clock. The vehicle time is ``t_sim`` in the
cycle record. Metadata records: ``twdrone.config`` ({"json": resolved config}), ``twdrone.versions``
and ``twdrone.run`` (the ``metadata`` argument) at the start, ``twdrone.stats`` at close.

Durability: the writer ends the open chunk and flushes the file at least every
``flush_interval`` s, so a writer killed outright (kill -9, power kept) loses at most the last
interval; ``read_log``/``repair_log`` read such a file up to its last complete record.
"""
from __future__ import annotations

import base64
import json
import logging
import math
import os
import platform
import struct
import threading
import time
from collections import deque
from importlib import metadata as _pkg_metadata

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .. import __version__
from . import foxglove as fg
from ..errors import LogError
from .record import CYCLE_TOPIC

_LOG = logging.getLogger(__name__)

MAVLINK_TOPICS = {"rx": "/mavlink/rx", "tx": "/mavlink/tx"}
SCENE_TOPIC, TF_TOPIC = "/scene/obstacles", "/tf"
POSE_TOPIC, REFERENCE_TOPIC, PATH_TOPIC = "/vehicle/pose", "/reference/pose", "/planner/path"
CYCLE_SCHEMA_NAME, MAVLINK_SCHEMA_NAME = "twdrone.Cycle", "twdrone.MavlinkRaw"
_FOXGLOVE_TOPICS = {SCENE_TOPIC: "foxglove.SceneUpdate", TF_TOPIC: "foxglove.FrameTransform",
                    POSE_TOPIC: "foxglove.PoseInFrame", REFERENCE_TOPIC: "foxglove.PoseInFrame",
                    PATH_TOPIC: "foxglove.PosesInFrame"}
PROFILE = "twdrone"

_NUM = {"type": ["number", "null"]}  # NaN and inf are written as null (JSON has neither)
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
CYCLE_SCHEMA = {
    "title": CYCLE_SCHEMA_NAME,
    "description": "One control cycle of twdrone-mav (see twdrone_mav/record.py); world frame NWU z-up",
    "type": "object",
    "required": ["cycle", "t_sim", "t_wall", "state", "mode"],
    "properties": {
        "cycle": {"type": "integer", "minimum": 0},
        "t_sim": _NUM, "t_wall": {"type": "number"}, "t_plan": _NUM,
        "state": {"type": "object", "required": ["xi", "eta", "xi_dot", "eta_dot"],
                  "properties": {k: _VEC3 for k in ("xi", "eta", "xi_dot", "eta_dot")}},
        "reference": {"type": ["object", "null"],
                      "properties": {"xi_d": _VEC3, "xi_dot_d": _VEC3}},
        "mode": {"enum": ["O-Ground", "N-Ground", "Flight", None]},  # null: a safe-action cycle
        "input_space": {"enum": ["ground", "flight", None]},
        "command": {"type": ["object", "null"], "properties": {
            "f": _NUM, "eta_d": _VEC3, "tau": {"oneOf": [_VEC3, {"type": "null"}]},
            "thrust_norm": _NUM}},
        "planner": {"type": ["object", "null"], "properties": {
            "min_cost": _NUM, "mean_cost": _NUM, "ess": _NUM, "lambda": _NUM, "collide_frac": _NUM,
            "plan_ms": _NUM, "blocks_used": {"type": "integer"}, "samples_used": {"type": "integer"},
            "overrun": {"type": "boolean"},
            "cost_terms": {"type": "object", "additionalProperties": _NUM}}},
        "plan": {"type": ["object", "null"],
                 "properties": {"positions": {"type": "array", "items": _VEC3}}},
        "replay": {"type": ["object", "null"], "properties": {
            "seed": {"type": "integer"}, "step": {"type": "integer"}, "u_prev_crc": {"type": "integer"}}},
        "safety": {"type": ["string", "null"]},
        "goals": {"type": ["array", "null"], "items": {"type": "object", "properties": {
            "goal": _VEC3, "accepted": {"type": "boolean"}, "reason": {"type": ["string", "null"]}}}},
        "reference_change": {"type": ["object", "null"], "properties": {
            "start": _VEC3, "goal": _VEC3, "t0": {"type": "number"}}},
    },
}
MAVLINK_SCHEMA = {
    "title": MAVLINK_SCHEMA_NAME,
    "description": "Raw MAVLink bytes as sent or received (one read or write); header fields are "
                   "those of the first packet in data, null when data does not start with one",
    "type": "object",
    "required": ["t_wall", "data"],
    "properties": {
        "t_wall": {"type": "number"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "len": {"type": "integer"},
        "mavlink": {"enum": [1, 2, None]},
        "msgid": {"type": ["integer", "null"]}, "name": {"type": ["string", "null"]},
        "sysid": {"type": ["integer", "null"]}, "compid": {"type": ["integer", "null"]},
        "seq": {"type": ["integer", "null"]},
    },
}

_STOP = object()
POLL_INTERVAL = 0.01  # s the writer sleeps when the queue is empty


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


def t_ns(t_wall) -> int:
    return int(round(float(t_wall) * 1e9))


def _finite(v) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


def _plain(obj):
    """JSON types only: numpy values become Python ones, NaN and inf become None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy array or scalar
        return _plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def encode_json(obj) -> bytes:
    """Compact JSON; the slow, sanitising path only when the fast one refuses (NaN, numpy)."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        return json.dumps(_plain(obj), allow_nan=False, separators=(",", ":")).encode()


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
                 inflation: float | None = None):
        if not 0 < flush_interval <= 1.0:
            raise ValueError(f"flush_interval must be in (0, 1] s (got {flush_interval})")
        if queue_size < 2:
            raise ValueError(f"queue_size must be >= 2 (got {queue_size})")
        self.path = os.fspath(path)
        self._config = config
        self._metadata = dict(metadata or {})
        self._obstacles = list(obstacles)
        vehicle = (config or {}).get("vehicle", {})
        if inflation is None and "d" in vehicle and "l" in vehicle:
            inflation = 0.5 * math.hypot(vehicle["d"], vehicle["l"])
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
        self._failed = False
        self._closed = False
        self._error: str | None = None
        self._thread: threading.Thread | None = None
        self._file = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._names: dict = {}
        self._stats: dict | None = None
        self._t_start = 0.0

    @classmethod
    def from_config(cls, path, cfg, metadata: dict | None = None) -> "McapLogger":
        """A logger set up from a params.Config (its [log] section and scenario obstacles)."""
        return cls(path, cfg.to_dict(), metadata, cfg.scenario.obstacles,
                   queue_size=cfg.log.queue_size, flush_interval=cfg.log.flush_interval,
                   chunk_size=cfg.log.chunk_size)

    # ---- control-thread side -------------------------------------------------------------
    def start(self) -> "McapLogger":
        """Open the file, write header, metadata, schemas and obstacles; start the writer thread."""
        if self._thread is not None:
            raise LogError(f"{self.path}: logger already started")
        try:
            os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
            self._file = open(self.path, "wb")
            self._t_start = time.time()
            self._open_writer()
        except OSError as exc:
            if self._file is not None:
                self._file.close()
            raise LogError(f"{self.path}: cannot write the log: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._run, name="twdrone-mcap-writer", daemon=True)
        self._thread.start()
        return self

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
        if self._failed or self._closed or self._thread is None:
            self._dropped[kind] += 1
            return False
        if len(self._queue) >= self._queue_size:
            self._dropped[kind] += 1
            return False
        self._queue.append(item)  # atomic; with several producers the bound may be passed by one each
        return True

    def stats(self, final: bool = False) -> dict:
        """Counts so far (written counts lag behind the queue while the writer runs). ``final``:
        the queue is drained, so whatever was offered and not written counts as dropped."""
        if self._stats is not None:
            return dict(self._stats)
        size = os.path.getsize(self.path) if os.path.exists(self.path) else 0
        if final:
            lost = {k: self._offered[k] - self._written[k] for k in self._offered}
        else:
            lost = {k: self._dropped[k] + self._unencodable[k] for k in self._dropped}
        return {
            "path": self.path,
            "written": sum(self._written.values()), "dropped": sum(lost.values()),
            "cycles_offered": self._offered["cycle"], "cycles_written": self._written["cycle"],
            "cycles_dropped": lost["cycle"],
            "mavlink_offered": self._offered["rx"] + self._offered["tx"],
            "mavlink_written": self._written["rx"] + self._written["tx"],
            "mavlink_dropped": lost["rx"] + lost["tx"],
            "unencodable": sum(self._unencodable.values()),
            "messages": self._messages, "bytes": size, "queue_max": self._queue_max,
            "duration_s": (time.time() - self._t_start) if self._t_start else 0.0,
            "error": self._error,
        }

    def close(self, timeout: float = 30.0) -> dict:
        """Drain the queue, write the summary and close the file; returns the stats.

        Drops are reported here as a warning on the ``twdrone_mav.evidence.log`` logger as well as in the
        stats (and in the file, as the ``twdrone.stats`` metadata record).
        """
        if self._stats is not None:
            return dict(self._stats)
        self._closed = True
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
        return dict(stats)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ---- writer-thread side ----------------------------------------------------------------
    def _open_writer(self):
        w = Writer(self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=f"twdrone-mav {__version__}")
        w.add_metadata("twdrone.config", {"json": json.dumps(_plain(self._config or {}))})
        w.add_metadata("twdrone.versions", versions())
        w.add_metadata("twdrone.run", {str(k): v if isinstance(v, str) else json.dumps(_plain(v))
                                       for k, v in self._metadata.items()})
        schemas = {CYCLE_SCHEMA_NAME: json.dumps(CYCLE_SCHEMA).encode(),
                   MAVLINK_SCHEMA_NAME: json.dumps(MAVLINK_SCHEMA).encode()}
        for name in set(_FOXGLOVE_TOPICS.values()):
            schemas[name] = fg.schema_bytes(name)
        ids = {name: w.register_schema(name, "jsonschema", data) for name, data in schemas.items()}
        topics = {CYCLE_TOPIC: CYCLE_SCHEMA_NAME, **{t: MAVLINK_SCHEMA_NAME for t in MAVLINK_TOPICS.values()},
                  **_FOXGLOVE_TOPICS}
        self._channels = {t: w.register_channel(t, "json", ids[s]) for t, s in topics.items()}
        self._writer = w
        if self._obstacles:
            self._add(SCENE_TOPIC, t_ns(self._t_start),
                      fg.scene_update(self._obstacles, t_ns(self._t_start), self._inflation))
        w.flush()

    def _add(self, topic: str, t: int, msg) -> None:
        data = msg if isinstance(msg, bytes) else encode_json(msg)
        self._writer.add_message(self._channels[topic], log_time=t, data=data, publish_time=t,
                                 sequence=self._messages & 0xFFFFFFFF)
        self._messages += 1

    def _run(self):
        """Poll the queue rather than wait on it: a waiting writer would wake on every append and
        take the interpreter from the control thread; polling lets it work in batches and give
        the interpreter back (sleep(0)) after every item."""
        try:
            self._names = _mavlink_names()
            last_flush = time.monotonic()
            while True:
                item = self._queue.popleft() if self._queue else None
                if item is _STOP:
                    break
                if item is not None:
                    self._queue_max = max(self._queue_max, len(self._queue) + 1)
                    self._handle(item)
                if time.monotonic() - last_flush >= self._flush_interval:
                    self._writer.flush()
                    last_flush = time.monotonic()
                time.sleep(0.0 if item is not None else min(POLL_INTERVAL, self._flush_interval / 4))
            self._finish()
        except Exception as exc:  # the control loop must go on; the failure is in the stats
            self._failed = True
            self._error = f"{type(exc).__name__}: {exc}"
            try:
                self._file.close()
            except OSError:
                pass

    def _handle(self, item):
        kind = item[0]
        try:
            if kind == "cycle":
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
        time.sleep(0)  # give the interpreter back between messages: at most one encoding waits
        state = rec.get("state") or {}
        xi, eta = state.get("xi"), state.get("eta")
        if xi is not None and eta is not None and _finite(xi) and _finite(eta):
            self._add(TF_TOPIC, t, fg.frame_transform(xi, eta, t))
            self._add(POSE_TOPIC, t, fg.pose_in_frame(xi, eta, t))
        xi_d = (rec.get("reference") or {}).get("xi_d")
        if xi_d is not None and _finite(xi_d):
            self._add(REFERENCE_TOPIC, t, fg.pose_in_frame(xi_d, None, t))
        positions = (rec.get("plan") or {}).get("positions")
        if positions is not None and len(positions) and all(_finite(p) for p in positions):
            path = fg.poses_in_frame(positions, t)
            time.sleep(0)
            self._add(PATH_TOPIC, t, path)

    def _write_mavlink(self, direction: str, t_wall: float, raw: bytes):
        head = mavlink_header(raw)
        msg = {"t_wall": t_wall, "data": base64.b64encode(raw).decode("ascii"), "len": len(raw),
               **head, "name": self._names.get(head["msgid"])}
        self._add(MAVLINK_TOPICS[direction], t_ns(t_wall), msg)

    def _finish(self):
        stats = self.stats(final=True)
        keep = ("cycles_offered", "cycles_written", "cycles_dropped", "mavlink_offered",
                "mavlink_written", "mavlink_dropped", "unencodable", "messages", "queue_max")
        self._writer.add_metadata("twdrone.stats", {k: str(stats[k]) for k in keep})
        self._writer.finish()
        self._file.close()


# ---- reading and recovery ----------------------------------------------------------------------
_TRUNCATION_ERRORS = (EndOfFile, McapError, struct.error, ValueError, EOFError)
try:
    import zstandard as _zstd
    _TRUNCATION_ERRORS = _TRUNCATION_ERRORS + (_zstd.ZstdError,)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    pass


class _Scan:
    """Sequential read of an MCAP file's records that stops cleanly at the first incomplete one.

    ``complete`` is True once the footer was read; ``truncated`` when reading stopped early.
    """

    def __init__(self, path, emit_chunks: bool = False):
        self.path = os.fspath(path)
        self.emit_chunks = emit_chunks
        self.complete = False
        self.truncated = False

    def __iter__(self):
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open the log: {exc.strerror or exc}") from None
        with f:
            reader = StreamReader(f, emit_chunks=self.emit_chunks, validate_crcs=True)
            records = reader.records
            first = True
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except _TRUNCATION_ERRORS as exc:
                    if first:
                        raise LogError(f"{self.path}: not an MCAP file ({exc})") from None
                    self.truncated = True
                    return
                first = False
                if isinstance(rec, Footer):
                    self.complete = True
                yield rec



def log_is_complete(path) -> bool:
    """True when the log ends with its footer (closed cleanly); False when it was cut short."""
    scan = _Scan(path, emit_chunks=True)  # no decompression: only whether the footer is there
    for _ in scan:
        pass
    return scan.complete

def _decode(channel: Channel, data: bytes):
    if channel.message_encoding != "json":
        return data
    msg = json.loads(data)
    if channel.topic in MAVLINK_TOPICS.values() and isinstance(msg, dict) and "data" in msg:
        msg["raw"] = base64.b64decode(msg["data"])
    return msg


def read_metadata(path) -> dict:
    """Every metadata record readable in the log: {name: {key: value}} (strings, as stored)."""
    out = {}
    for rec in _Scan(path, emit_chunks=True):
        if isinstance(rec, Metadata):
            out[rec.name] = dict(rec.metadata)
    return out


def read_log(path):
    """(metadata, messages) of a complete or truncated twdrone log.

    ``metadata`` is {name: {key: value}} as read_metadata gives it; ``messages`` is a lazy
    iterator of (topic, log_time_ns, message): a dict for JSON channels (MAVLink ones also get
    ``raw``, the decoded bytes), bytes otherwise, in file order, up to the last complete chunk.
    """
    meta = read_metadata(path)
    if "twdrone.config" not in meta and "twdrone.versions" not in meta:
        raise LogError(f"{os.fspath(path)}: not a twdrone log (no twdrone.config metadata)")
    return meta, _messages(path)


def _messages(path):
    channels = {}
    for rec in _Scan(path):
        if isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message) and rec.channel_id in channels:
            ch = channels[rec.channel_id]
            yield ch.topic, rec.log_time, _decode(ch, rec.data)


def read_config(path) -> dict:
    """The resolved config the run used (metadata ``twdrone.config``)."""
    meta, _ = read_log(path)
    try:
        return json.loads(meta["twdrone.config"]["json"])
    except (KeyError, ValueError):
        raise LogError(f"{os.fspath(path)}: the twdrone.config metadata is missing or not JSON") from None


def read_cycles(path) -> list[dict]:
    """The cycle records of a log, in file order (= cycle order)."""
    _, messages = read_log(path)
    cycles = [m for topic, _, m in messages if topic == CYCLE_TOPIC]
    if not cycles:
        raise LogError(f"{os.fspath(path)}: no {CYCLE_TOPIC} records in the log")
    return cycles


def repair_log(src, dst, edit_cycle=None) -> dict:
    """Write a complete MCAP copy (with summary and indexes) of everything readable in ``src``.

    edit_cycle(record), if given, may change each cycle record in place before it is written
    (deriving one log from another, e.g. to test replay against a tampered copy).
    Returns {"messages", "metadata", "cycles", "truncated" (src had no footer), "path"}.
    """
    src, dst = os.fspath(src), os.fspath(dst)
    if os.path.abspath(src) == os.path.abspath(dst):
        raise LogError(f"{src}: repair_log needs a different output file")
    if not os.path.exists(src):
        raise LogError(f"{src}: no such log")
    read_log(src)  # raises LogError unless a twdrone log
    scan = _Scan(src)
    counts = {"messages": 0, "metadata": 0, "cycles": 0}
    schema_ids, channel_ids, cycle_channels = {}, {}, set()
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=f"twdrone-mav {__version__} repair_log")
        for rec in scan:
            if isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                         schema_ids.get(rec.schema_id, 0), rec.metadata)
                if rec.topic == CYCLE_TOPIC:
                    cycle_channels.add(rec.id)
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
                counts["metadata"] += 1
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                data = rec.data
                if edit_cycle is not None and rec.channel_id in cycle_channels:
                    record = json.loads(data)
                    edit_cycle(record)
                    data = json.dumps(record, separators=(",", ":"), allow_nan=False).encode()
                w.add_message(channel_ids[rec.channel_id], log_time=rec.log_time, data=data,
                              publish_time=rec.publish_time, sequence=rec.sequence)
                counts["messages"] += 1
                counts["cycles"] += rec.channel_id in cycle_channels
        w.finish()
    return {**counts, "truncated": not scan.complete, "path": dst}
