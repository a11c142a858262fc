"""A stand-in for link.transport.Transport where a test calls a message handler itself: the
lock, the counts and the handlers table the link's receivers use, no socket."""
from __future__ import annotations

import collections
import threading
import types


class FakeTransport:
    def __init__(self):
        self.lock = threading.Lock()
        self.counts = collections.Counter()
        self.handlers = {}


def message(defaults: dict, **kw):
    """A received message as an object with the given fields (defaults, then kw)."""
    return types.SimpleNamespace(**{**defaults, **kw})
