"""Waiting in tests for something another thread or process does."""
import time


def wait_until(pred, timeout=10.0, period=0.005):
    """Poll pred until it returns something truthy, and return that; after timeout s return its
    last value. A bound against a hang, not a speed requirement."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(period)
    return pred()
