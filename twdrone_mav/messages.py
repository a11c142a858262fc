"""Where the library's messages go: `logging` (a logger per module, below "twdrone_mav"); the
entry points (the CLI, the SITL's own process) decide what prints, with `log_to_stderr`."""
from __future__ import annotations

import logging
import sys

# The library's loggers all sit below this one (`logging.getLogger(__name__)` in each module).
LIBRARY_LOGGER = "twdrone_mav"


class _CurrentStderr(logging.StreamHandler):
    """A handler that writes to whatever sys.stderr is when a message comes (a test's capture, a
    redirected stream), not to the stream of the moment it was made."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def log_to_stderr(level: int = logging.INFO) -> logging.Handler:
    """The CLI's logging: the library's messages (the `twdrone_mav` loggers) at `level` and above
    on stderr, bare ("%(message)s"), as the prints they replaced wrote them. Installed once per
    process (another call returns the same handler); a library user who never calls it sees only
    warnings, through Python's last-resort handler."""
    logger = logging.getLogger(LIBRARY_LOGGER)
    for handler in logger.handlers:
        if isinstance(handler, _CurrentStderr):
            break
    else:
        handler = _CurrentStderr()
        handler.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(handler)
    handler.setLevel(level)
    logger.setLevel(level)
    return handler
