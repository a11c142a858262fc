"""Reading a twdrone log (schema.py), complete or cut short: its metadata, messages and cycles.

A log whose writer was killed has no footer and may end inside a record; everything up to the
last complete record is read, and ``log_is_complete`` tells the two apart.

The cycle records come typed (record.py `CycleRecord`: ``rec.state.vector()``, ``rec.command.f``)
from ``iter_cycle_records`` / ``read_cycle_records``, or with the log's metadata, config and
completeness from ``read_run`` (all records held) or ``stream_run`` (read again at each pass); an older log's missing keys read as None, and
``LoggedRun.logged_fields`` tells such a key from a logged null. ``read_cycles`` gives the
records as the logged dicts.

Every function that takes a log's path also takes a run folder: its segments (log.mcap,
log.0002.mcap ..., run_folders.segments) are read as one log, in order; their metadata is the
first's, but for ``twdrone.stats`` and ``twdrone.segment``, the last's.
"""
from __future__ import annotations

import base64
import json
import os
import struct
from dataclasses import dataclass
from typing import Iterator

import orjson
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from ..errors import LogError
from .record import CYCLE_TOPIC, CycleRecord
from .run_folders import segments
from .schema import MAVLINK_TOPICS

_TRUNCATION_ERRORS = (EndOfFile, McapError, struct.error, ValueError, EOFError)
try:
    import zstandard as _zstd
    _TRUNCATION_ERRORS = _TRUNCATION_ERRORS + (_zstd.ZstdError,)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    pass


class RecordScan:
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
    """True when the log (each of a folder's segments) ends with its footer (closed cleanly);
    False when it was cut short."""
    for f in segments(path):
        scan = RecordScan(f, emit_chunks=True)  # no decompression: only whether the footer is there
        for _ in scan:
            pass
        if not scan.complete:
            return False
    return True


def _decode(channel: Channel, data: bytes):
    if channel.message_encoding != "json":
        return data
    try:
        msg = orjson.loads(data)   # a fifth of json's time: an hour's log is 180 000 records
    except orjson.JSONDecodeError:   # what orjson refuses (NaN from another writer): json's rules
        msg = json.loads(data)
    if channel.topic in MAVLINK_TOPICS.values() and isinstance(msg, dict) and "data" in msg:
        msg["raw"] = base64.b64decode(msg["data"])
    return msg


def read_metadata(path) -> dict:
    """Every metadata record readable in the log: {name: {key: value}} (strings, as stored); of
    a run folder, the first segment's but for the last's stats and segment records."""
    out = {}
    for i, f in enumerate(segments(path)):
        for rec in RecordScan(f, emit_chunks=True):
            if isinstance(rec, Metadata) and (i == 0 or rec.name in _PER_SEGMENT):
                out[rec.name] = dict(rec.metadata)
    return out


_PER_SEGMENT = ("twdrone.stats", "twdrone.segment")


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


def _messages(path, topic: str | None = None):
    """(topic, log_time, message) of every message, or of one topic's only (the others are not
    decoded)."""
    for f in segments(path):
        channels = {}   # each segment registers its own
        for rec in RecordScan(f):
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message) and rec.channel_id in channels:
                ch = channels[rec.channel_id]
                if topic is None or ch.topic == topic:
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


def iter_cycles(path) -> Iterator[dict]:
    """The cycle records of a log as the logged dicts, lazily, in order (a long log's figures:
    decimation.py types only what it keeps). LogError (at once) if it is not a twdrone log."""
    read_log(path)   # LogError now, not at the first next()
    return (m for _, _, m in _messages(path, CYCLE_TOPIC) if isinstance(m, dict))


# ---------------------------------------------------------------------------------- typed
def iter_cycle_records(path) -> Iterator[CycleRecord]:
    """The cycle records of a log as CycleRecords, lazily, in file order (= cycle order), up to
    the last complete chunk of a log cut short. LogError (at once) if it is not a twdrone log."""
    _, messages = read_log(path)
    return (CycleRecord.from_dict(m) for topic, _, m in messages
            if topic == CYCLE_TOPIC and isinstance(m, dict))


def read_cycle_records(path) -> list[CycleRecord]:
    """The cycle records of a log as CycleRecords, in order; LogError if there are none."""
    records = list(iter_cycle_records(path))
    if not records:
        raise LogError(f"{os.fspath(path)}: no {CYCLE_TOPIC} records in the log")
    return records


@dataclass
class LoggedRun:
    """A twdrone log read whole (read_run) or streamed (stream_run): what a replay, identify or
    the plots need of it."""
    path: str
    metadata: dict               # {name: {key: value}}, as read_metadata gives it
    config: dict                 # the resolved config the run used (twdrone.config), as logged
    records: list[CycleRecord] | StreamedRecords   # the cycle records, in order
    complete: bool               # the file has its footer (closed cleanly)
    stats: dict | None           # the logger's twdrone.stats metadata (written at close), if any
    # the keys the cycle records hold, top level and one below ("planner.late"), in any record:
    # an older log's missing key reads as None in `records`; this tells it from a logged null
    logged_fields: frozenset[str] = frozenset()

    def build_config(self):
        """The run's config as a settings.Config; LogError if the logged one does not rebuild."""
        from ..settings import ConfigError, config_from_dict
        try:
            return config_from_dict(self.config)
        except ConfigError as exc:
            raise LogError(f"{self.path}: the logged config does not rebuild: {exc}") from None

    def seed(self, default: int) -> int:
        """The planner seed of the run: the first record's replay key that says one, else the run
        metadata's (twdrone.run seed), else ``default`` (the config's planner.seed)."""
        for rec in self.records:
            if rec.replay is not None and isinstance(rec.replay.seed, int):
                return rec.replay.seed
        try:
            return int((self.metadata.get("twdrone.run") or {}).get("seed"))
        except (TypeError, ValueError):
            return default


def _run_header(path):
    """(path, metadata, config, messages) of a twdrone log, or the LogError read_run and
    stream_run share: missing, not a twdrone log, no readable config."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LogError(f"{path}: no such log")
    meta, messages = read_log(path)   # LogError now for a folder without a log
    try:
        config = json.loads(meta["twdrone.config"]["json"])
    except (KeyError, ValueError):
        raise LogError(f"{path}: the twdrone.config metadata is missing or not JSON") from None
    return path, meta, config, messages


def _no_records(path):
    return LogError(f"{path}: no {CYCLE_TOPIC} records in the log")


def read_run(path) -> LoggedRun:
    """Read a complete or truncated twdrone log; LogError if it is missing, not a twdrone log, has
    no cycle records or no readable config."""
    path, meta, config, messages = _run_header(path)
    records, fields = [], set()
    for topic, _, m in messages:
        if topic == CYCLE_TOPIC and isinstance(m, dict):
            records.append(CycleRecord.from_dict(m))
            fields.update(_keys(m))
    if not records:
        raise _no_records(path)
    return LoggedRun(path, meta, config, records, log_is_complete(path), meta.get("twdrone.stats"),
                     frozenset(fields))


class StreamedRecords:
    """A log's cycle records, read from the file again at each iteration and typed one at a time:
    an hour's 180 000 records never held at once (a replay over a run folder)."""

    def __init__(self, path: str):
        self.path = path

    def __iter__(self) -> Iterator[CycleRecord]:
        return (CycleRecord.from_dict(m) for _, _, m in _messages(self.path, CYCLE_TOPIC)
                if isinstance(m, dict))


def stream_run(path) -> LoggedRun:
    """read_run's LoggedRun, but its records streamed (StreamedRecords: each pass reads the log
    again) and no logged_fields; the same LogErrors, at once."""
    path, meta, config, _ = _run_header(path)
    records = StreamedRecords(path)
    if next(iter(records), None) is None:
        raise _no_records(path)
    return LoggedRun(path, meta, config, records, log_is_complete(path), meta.get("twdrone.stats"))


def _keys(d: dict):
    for k, v in d.items():
        yield k
        if isinstance(v, dict):
            yield from (f"{k}.{kk}" for kk in v)
