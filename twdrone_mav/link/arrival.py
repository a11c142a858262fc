"""Waiting for a vehicle that is not there yet: a companion computer boots before (or without)
its flight controller, and a USB flight controller's device appears only when it is plugged in.

    open_when_present(link, wait_s, stopped, report) -> bool

Waits for the serial device to exist, opens the link (retrying while the device refuses, e.g.
udev has not yet set its permissions), then waits for the vehicle's HEARTBEAT; says what it is
waiting for once, then every REMIND_S. wait_s = 0 waits for ever. Returns False when stopped()
(SIGTERM, Ctrl-C) ends the wait; LinkTimeout when wait_s runs out, naming what never came.
"""
from __future__ import annotations

import os
import time

from ..errors import LinkError, LinkTimeout
from .transport import parse_connection

REMIND_S = 30.0
POLL_S = 0.25


def open_when_present(link, wait_s: float, stopped, report, clock=time.monotonic, sleep=time.sleep) -> bool:
    args = parse_connection(link.url)
    t0 = clock()
    said = {}

    def remaining():
        return wait_s - (clock() - t0) if wait_s > 0 else float("inf")

    def note(key, text):
        now = clock()
        if key not in said or now - said[key] >= REMIND_S:
            said[key] = now
            waited = f" (waiting {now - t0:.0f} s" + (f" of {wait_s:g} s)" if wait_s > 0 else ")")
            report(f"twdrone: {text}{waited}")

    def give_up(what):
        raise LinkTimeout(f"{what} within --wait-vehicle {wait_s:g} s; giving up, nothing was sent")

    if args.kind == "serial":
        while not os.path.exists(args.device):
            if stopped():
                return False
            if remaining() <= 0:
                give_up(f"{args.device} did not appear")
            note("device", f"waiting for {args.device}: not present (is the flight controller "
                           f"connected and powered?)")
            sleep(POLL_S)
    while True:
        try:
            link.open()
            break
        except LinkError as exc:
            if stopped():
                return False
            if remaining() <= 0:
                give_up(f"{link.url} could not be opened ({exc})")
            note("open", f"cannot open {link.url} yet: {exc}")
            sleep(1.0)
    while True:
        try:
            link.wait_heartbeat(max(min(REMIND_S, remaining(), 1.0), 0.05))
            if said:
                report(f"twdrone: vehicle found on {link.url} after {clock() - t0:.0f} s")
            return True
        except LinkTimeout:
            if stopped():
                return False
            if remaining() <= 0:
                give_up(f"no HEARTBEAT from system {link.cfg.system_id} on {link.url}")
            note("heartbeat", f"no HEARTBEAT on {link.url} yet (PX4: MAV_1_CONFIG = TELEM 2, "
                              f"MAV_1_MODE = Onboard, SER_TEL2_BAUD = the URL's baud)")
