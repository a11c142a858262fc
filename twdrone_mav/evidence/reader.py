"""Reading a twdrone log (schema.py), complete or cut short: its metadata, messages and cycles.

A log whose writer was killed has no footer and may end inside a record; everything up to the
last complete record is read, and ``log_is_complete`` tells the two apart.
"""
from __future__ import annotations

import base64
import json
import os
import struct

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from ..errors import LogError
from .record import CYCLE_TOPIC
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
    """True when the log ends with its footer (closed cleanly); False when it was cut short."""
    scan = RecordScan(path, emit_chunks=True)  # no decompression: only whether the footer is there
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
    for rec in RecordScan(path, emit_chunks=True):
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
    for rec in RecordScan(path):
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
