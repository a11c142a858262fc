"""Synthetic but realistic cycle records (record.py) and MAVLink packets for the log tests.

A drive from the start towards the goal of config/paper.toml that hops over the lying cylinder
at x = 2 m (Flight), with N-Ground around the hop, like the paper's Fig. 5.
"""
from __future__ import annotations

import math
import time

import numpy as np

from twdrone_mav.evidence.record import state_dict, vec

PERIOD = 0.02
HORIZON = 100


def _z(x):
    """A hop of 0.3 m over x in [1.7, 2.3]."""
    s = (x - 1.7) / 0.6
    return 0.3 * math.sin(math.pi * s) if 0.0 < s < 1.0 else 0.0


def _mode(z):
    return "Flight" if z > 0.1261 else ("N-Ground" if z > 0.0 else "O-Ground")


def make_record(i: int, n: int = 200, t_wall: float | None = None, seed: int = 0, scale: float = 1.0) -> dict:
    rng = np.random.default_rng(seed * 100003 + i)
    s = i / max(n - 1, 1)
    x = 3.0 * s * scale
    y = 0.5 * s * s
    z = _z(x)
    xi = np.array([x, y, z]) + rng.normal(0, 1e-3, 3) * (z > 0)
    eta = np.array([0.1 * math.sin(2 * math.pi * s), -0.2 * (z > 0), 0.05 * math.sin(9 * s)])
    xi_dot = np.array([3.0 / (n * PERIOD), y / max(s, 1e-3) * 2 / (n * PERIOD), 0.0])
    eta_dot = rng.normal(0, 0.01, 3)
    mode = _mode(z)
    f = 0.938 * 9.81 * (1.1 if mode == "Flight" else 0.2) + rng.normal(0, 0.1)
    eta_d = eta + rng.normal(0, 0.02, 3)
    ts = np.linspace(0.0, 1.0, HORIZON)
    plan = [[x + 0.5 * t, y + 0.05 * t, _z(x + 0.5 * t)] for t in ts]
    xi_d = np.array([min(3.0, x + 0.05), min(0.5, y + 0.01), 0.0])
    return {
        "cycle": i,
        "t_sim": i * PERIOD,
        "t_wall": time.time() if t_wall is None else t_wall,
        "state": state_dict(np.concatenate([xi, eta, xi_dot, eta_dot])),
        "reference": {"xi_d": vec(xi_d), "xi_dot_d": [0.5, 0.05, 0.0]},
        "t_plan": i * PERIOD + PERIOD,
        "mode": mode,
        "input_space": "flight" if mode != "O-Ground" else "ground",
        "command": {"f": float(f), "eta_d": vec(eta_d), "tau": None, "thrust_norm": float(f / 18.4)},
        "planner": {"min_cost": float(1e3 + rng.random() * 10), "mean_cost": float(5e4 + rng.random()),
                    "ess": float(30 + rng.random() * 20), "collide_frac": float(rng.random() * 0.1),
                    "plan_ms": float(8 + rng.random() * 3), "overrun": False,
                    "cost_terms": {"tracking": 600.0, "velocity": 200.0, "input": 50.0, "control": 20.0,
                                   "collision": 0.0, "terminal": 130.0 + i}},
        "plan": {"positions": plan},
        "replay": {"seed": seed, "step": i, "u_prev_crc": (i * 2654435761) & 0xFFFFFFFF},
        "safety": None,
    }


def mavlink_packets(n: int = 8) -> list[bytes]:
    """A few real MAVLink 2 packets: telemetry the companion receives and a setpoint it sends."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        t = k * 10
        out.append(mav.attitude_encode(t, 0.01 * k, -0.02, 0.1, 0.0, 0.0, 0.0).pack(mav))
        out.append(mav.local_position_ned_encode(t, 0.1 * k, 0.0, -0.2, 0.5, 0.0, 0.0).pack(mav))
        out.append(mav.heartbeat_encode(2, 12, 129, 6 << 16, 4).pack(mav))
    return out
