"""`twdrone check --connect URL`: the preflight report a pilot reads before flying.

One line per check (control/preflight.py says what each reads), OK / WARN / FAIL with the fix,
then "ready" (exit 0) or "not ready: N problems" (exit 1). A URL or config that cannot be used is
exit 2 (cli.py). Nothing is armed or switched; only wrong parameters are read, never set.
"""
from __future__ import annotations

import sys

from ..control import preflight
from ..control.session import load_run_config
from ..link.connection import Link
from ..settings import ConfigError


def main_check(args, file=sys.stdout) -> int:
    if not args.window > 0:
        raise ConfigError(f"--window must be > 0 s (got {args.window:g})")
    cfg = load_run_config(args, args.connect)
    link = Link(cfg.link, cfg.vehicle)       # LinkError on a bad URL: exit 2 (cli.py)
    with link:
        items = preflight.evaluate(preflight.gather(link, cfg, window_s=args.window))
    for item in items:
        print(item.line(), file=file)
    print(preflight.verdict(items), file=file, flush=True)
    return 0 if not preflight.problems(items) else 1
