"""Does the live view (`--live`) disturb the control loop? Two measurements:

1. Synthetic loop: a 50 Hz loop with a 2 ms pure-Python computation per cycle (it holds the GIL,
   the worst case for the publisher thread), publishing a realistic cycle record (a 100-point
   plan) each cycle, in three variants that alternate in blocks so that load from elsewhere hits
   them alike: no live view; live view, nobody connected; live view with a Foxglove WebSocket
   client subscribed to every topic (a separate process, as the Foxglove app is). Reported:
   wake-up jitter p50/p99/max, deadline misses, the publish call's time, messages the client got.
2. `twdrone sim --realtime` on the paper scenario, seeds 0..N-1, without and with `--live` and a
   connected client: overruns, loop jitter p99 (summary.json), goal reached, records dropped.

    .venv/bin/python benchmarks/live_jitter.py [--seconds 20] [--seeds 3] [--json OUT]
        [--sim-set KEY=VALUE ...]   (config overrides for the sims, e.g. a lighter planner)

The machine's load average is recorded with the results: on a shared machine it, not the live
view, decides most of the overruns, which is why the variants alternate.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from benchmarks.log_jitter import paced, pct  # noqa: E402
from benchmarks.provenance import stamp  # noqa: E402
from twdrone_mav.evidence.live import LiveView  # noqa: E402
from twdrone_mav.settings import load_config  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def client_main(port: int, seconds: float) -> None:
    """--client: subscribe to every channel, count messages until the server goes or time is up."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    n = size = 0
    end = time.monotonic() + seconds
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                 open_timeout=30) as ws:
        subscribed = False
        try:
            while (left := end - time.monotonic()) > 0:
                try:
                    msg = ws.recv(timeout=min(left, 1.0))
                except TimeoutError:
                    continue
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op["op"] == "advertise" and not subscribed:
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in op["channels"]]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        subscribed = True
                elif msg[0] == 1:
                    n += 1
                    size += len(msg)
        except ConnectionClosed:
            pass
    print(json.dumps({"messages": n, "bytes": size}), flush=True)


def start_client(port: int, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--client", str(port),
                             "--client-seconds", str(seconds)], stdout=subprocess.PIPE, text=True)


def synthetic_block(seconds, variant, cfg, rate=50, compute_ms=2.0):
    live = client = None
    if variant != "no live view":
        live = LiveView("127.0.0.1:0", cfg).start()
        if variant == "live view + client":
            client = start_client(live.port, seconds + 30)
            time.sleep(1.5)  # connected and subscribed before the timed part
    late, calls, misses = paced(seconds, rate, compute_ms,
                                lambda i, rec: live.publish(rec) if live is not None else None)
    n = int(seconds * rate)
    stats = live.close() if live is not None else None
    got = json.loads(client.communicate(timeout=60)[0]) if client is not None else None
    return {"late": late, "calls": calls, "misses": misses, "cycles": n, "live": stats, "client": got}


def synthetic(seconds, blocks):
    cfg = load_config()
    variants = ("no live view", "live view, no client", "live view + client")
    acc = {v: {"late": [], "calls": [], "misses": 0, "cycles": 0, "dropped": 0, "messages": 0}
           for v in variants}
    for _ in range(blocks):
        for v in variants:
            r = synthetic_block(seconds / blocks, v, cfg)
            a = acc[v]
            a["late"] += r["late"]
            a["calls"] += r["calls"]
            a["misses"] += r["misses"]
            a["cycles"] += r["cycles"]
            a["dropped"] += (r["live"] or {}).get("dropped", 0)
            a["messages"] += (r["client"] or {}).get("messages", 0)
    rows = []
    for v, a in acc.items():
        rows.append({"variant": v, "cycles": a["cycles"],
                     "jitter_ms": {"p50": pct(a["late"], 50), "p99": pct(a["late"], 99),
                                   "max": pct(a["late"], 100)},
                     "deadline_misses": a["misses"],
                     "publish_us": {"p50": 1e3 * pct(a["calls"], 50), "p99": 1e3 * pct(a["calls"], 99)},
                     "records_dropped": a["dropped"], "client_messages": a["messages"]})
    return rows


def sim_run(seed, live, out, overrides=()):
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--realtime", "--quiet", "--no-plots",
           "--seed", str(seed), "--out", out, *(a for o in overrides for a in ("--set", o))]
    if live:
        cmd += ["--live", "127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    client = None
    for line in proc.stderr:
        m = re.match(r"live view: ws://[\d.]+:(\d+)", line)
        if m:
            client = start_client(int(m.group(1)), 120)
            break
    proc.communicate(timeout=300)
    got = json.loads(client.communicate(timeout=150)[0]) if client is not None else None
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    return {"seed": seed, "live": live, "reached_goal": s["reached_goal"], "overruns": s["overruns"],
            "cycles": s["cycles"], "jitter_p99_ms": s["loop_jitter_ms"]["p99"],
            "records_dropped": (s.get("live") or {}).get("dropped"),
            "client_messages": (got or {}).get("messages")}


def sims(seeds, overrides=()):
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            for live in (False, True):  # alternate, so load from elsewhere hits both alike
                rows.append(sim_run(seed, live, os.path.join(tmp, f"{seed}-{live}"), overrides))
                print(rows[-1], file=sys.stderr, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="synthetic loop seconds per variant")
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=3, help="sim runs per variant (0: none)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--sim-set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for the sims (repeatable)")
    ap.add_argument("--client", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--client-seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.client is not None:
        return client_main(a.client, a.client_seconds)
    result = {"machine": os.uname().nodename, "date": time.strftime("%Y-%m-%d %H:%M"),
              "load_average_before": os.getloadavg(), "sim_overrides": a.sim_set,
              "synthetic": synthetic(a.seconds, a.blocks),
              "sim": sims(a.seeds, a.sim_set) if a.seeds else []}
    result["load_average_after"] = os.getloadavg()
    result = stamp(result, None, a.sim_set)
    text = json.dumps(result, indent=1)
    if a.json:
        with open(a.json, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
