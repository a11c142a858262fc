"""The planner's memory between steps (the warm start): the last plan shifted by one step, and
remembered commands brought next to the measured yaw."""
from __future__ import annotations

import math

import numpy as np


def near_yaw(u, psi):
    """u (..., 4) with its yaw column moved by whole turns to within pi of psi: the planner's
    remembered commands and the measured yaw may lie on either side of the +-pi wrap."""
    u = np.array(u, dtype=float)
    u[..., 1] = psi + (u[..., 1] - psi + math.pi) % (2.0 * math.pi) - math.pi
    return u


def shift(u):
    """Warm start: drop the applied input, repeat the last one."""
    out = np.empty_like(u)
    out[:-1] = u[1:]
    out[-1] = u[-1]
    return out
