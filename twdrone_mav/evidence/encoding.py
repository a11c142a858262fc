"""How the log and the live view encode a message: compact JSON of plain types, times in ns."""
from __future__ import annotations

import json
import math

import orjson

# numpy arrays and scalars as lists and numbers, int keys as strings, NaN and inf as null: what
# plain() makes of them, in C (a cycle record: 15 us against json's 155 us here,
# benchmarks/encode_cost.py)
_ORJSON = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def t_ns(t_wall) -> int:
    """A time.time() stamp in integer nanoseconds (MCAP and Foxglove time)."""
    return int(round(float(t_wall) * 1e9))


def plain(obj):
    """JSON types only: numpy values become Python ones, NaN and inf become None."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy array or scalar
        return plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def encode_json(obj) -> bytes:
    """Compact JSON of plain() types. orjson, in C: it holds the GIL, as json does, but a tenth
    as long (the log's writer and the live view share it with the control thread); what it
    refuses (a strided numpy view, an int beyond 64 bits) takes the slow, sanitising path."""
    try:
        return orjson.dumps(obj, option=_ORJSON)
    except TypeError:
        return json.dumps(plain(obj), allow_nan=False, separators=(",", ":")).encode()
