"""What the log's writer spends per cycle record: its JSON and its Foxglove messages (issue 22).

    python benchmarks/encode_cost.py LOG.mcap [--records 200]

Times, over LOG's cycle records, the standard library's json.dumps (the writer's encoder before
orjson), evidence.encoding.encode_json (orjson) and evidence.foxglove.from_cycle (building the
messages, and building plus encoding them): us per record, median of 5 passes. The writer runs
beside the control thread and holds the interpreter while it encodes.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from twdrone_mav.evidence import foxglove as fg  # noqa: E402
from twdrone_mav.evidence.encoding import encode_json  # noqa: E402
from twdrone_mav.evidence.reader import read_cycles  # noqa: E402
from provenance import stamp  # noqa: E402


def per_record_us(fn, records, passes: int = 5) -> float:
    times = []
    for _ in range(passes):
        t0 = time.perf_counter()
        for rec in records:
            fn(rec)
        times.append((time.perf_counter() - t0) / len(records))
    return round(1e6 * statistics.median(times), 1)


def stdlib_json(obj) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("log")
    p.add_argument("--records", type=int, default=200)
    args = p.parse_args()
    records = read_cycles(args.log)[:args.records]
    if not records:
        raise SystemExit(f"{args.log}: no cycle records")
    out = {
        "records": len(records),
        "cycle_stdlib_json_us": per_record_us(stdlib_json, records),
        "cycle_encode_json_us": per_record_us(encode_json, records),
        "foxglove_build_us": per_record_us(lambda r: list(fg.from_cycle(r, 0)), records),
        "foxglove_build_encode_us": per_record_us(
            lambda r: [encode_json(m) for _, m in fg.from_cycle(r, 0)], records),
        "foxglove_build_stdlib_json_us": per_record_us(
            lambda r: [stdlib_json(m) for _, m in fg.from_cycle(r, 0)], records),
    }
    print(json.dumps(stamp({"log": str(args.log), **out}), indent=1))


if __name__ == "__main__":
    main()
