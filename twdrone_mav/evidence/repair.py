"""Recovery of a log cut short: a complete copy, with summary and indexes, of what is readable."""
from __future__ import annotations

import json
import os

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from .. import __version__
from ..errors import LogError
from .reader import RecordScan, read_log
from .record import CYCLE_TOPIC
from .schema import PROFILE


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
    scan = RecordScan(src)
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
