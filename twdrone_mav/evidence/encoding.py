"""How the log and the live view encode a message: compact JSON of plain types, times in ns."""
from __future__ import annotations

import json
import math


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
    """Compact JSON; the slow, sanitising path only when the fast one refuses (NaN, numpy)."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        return json.dumps(plain(obj), allow_nan=False, separators=(",", ":")).encode()
