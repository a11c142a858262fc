"""A fixed setpoint sequence flown by the SITL vehicle (ideal profile): drive, lift off, roll,
fall back, touch down, then torque setpoints. `python tests/helpers/ideal_reference.py OUT.npz`
records the states after every advance; tests/data/ideal_reference.npz was recorded on main at 4a17dd1,
before the realistic profile existed, and test_sitl_effects checks the ideal profile against it bit
for bit."""
from __future__ import annotations

import sys

import numpy as np

from twdrone_mav.sitl.vehicle import Mode, Vehicle
from twdrone_mav.settings import load_config


def fly(cfg) -> np.ndarray:
    v = Vehicle(cfg)
    hover = cfg.vehicle.m * cfg.vehicle.g
    v.set_attitude_target([0.0, 0.0, 0.0], 0.0, 0.0)
    v.request_mode(Mode.OFFBOARD, 0.0)
    v.arm(0.0)
    states = []
    for c in range(200):  # 4 s of 20 ms setpoints
        t = 0.02 * c
        if t < 1.0:
            eta_d, f = [0.3 * t, -0.15, 0.0], 0.5 * hover
        elif t < 1.8:
            eta_d, f = [0.3, 0.05, 0.12 * np.sin(6 * t)], 1.25 * hover
        elif t < 3.0:
            eta_d, f = [0.3, -0.05, 0.0], 0.6 * hover
        else:
            eta_d, f = None, 0.8 * hover
        if eta_d is None:
            v.set_torque_target([0.01, -0.02, 0.005], f, 0.0)
        else:
            v.set_attitude_target(eta_d, f, 0.0)
        v.advance(20)
        p = v.plant
        states.append(np.concatenate([p.x, p.body_rates(), [p.t, float(p.on_ground)]]))
    return np.array(states)


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], states=fly(load_config()))
