"""Offboard control: entering it (the setpoint stream first) and the two setpoint messages.

Thrust is normalised by vehicle.thrust_max (0..1), torques by vehicle.torque_max (-1..1, FRD);
frames are converted at this boundary only (model/frames.py).
"""
from __future__ import annotations

import math
import threading
import time
from typing import Callable

import numpy as np

from ..errors import LinkError
from ..model import frames
from ..settings import VehicleConfig
from .action import Action
from .transport import AUTOPILOT_COMPONENT, Transport

ATTITUDE_IGNORE_BODY_RATES = 0b0000_0111  # SET_ATTITUDE_TARGET type_mask bits 0-2


class Offboard:
    def __init__(self, transport: Transport, action: Action, vehicle_cfg: VehicleConfig):
        self._t = transport
        self._action = action
        self.vehicle = vehicle_cfg

    def start_offboard(self, send_setpoint: Callable[[], None], *, count: int = 10,
                       period: float = 0.05, keepalive: bool = True) -> None:
        """The PX4 rule: stream setpoints first, then switch mode and arm.

        Calls send_setpoint() count times, period s apart (default 10 in 0.5 s), then
        set_offboard() and arm(). With keepalive, a helper thread keeps calling send_setpoint()
        every period s until both are acknowledged, so a slow ACK cannot starve the stream, and
        each command goes out right after a setpoint of its own: a process that stalls (a busy
        host) wakes with the ACK it waited for and would otherwise send the arm before the helper
        had its turn, to a vehicle whose stream lapsed ("no offboard signal"). Pass
        keepalive=False in lockstep (each setpoint advances the vehicle; the stream stays live in
        sim time while nothing is sent). Raises what set_offboard()/arm() raise.
        """
        for i in range(count):
            send_setpoint()
            if i + 1 < count:
                time.sleep(period)
        if not keepalive:
            self._action.set_offboard()
            self._action.arm()
            return
        done = threading.Event()
        failure: list[BaseException] = []
        one_at_a_time = threading.Lock()    # the caller's setpoints and the helper's

        def fresh_setpoint():
            with one_at_a_time:
                send_setpoint()

        def stream():
            while not done.wait(period):
                try:
                    fresh_setpoint()
                except BaseException as exc:  # noqa: BLE001 - handed to the caller below
                    failure.append(exc)
                    return

        helper = threading.Thread(target=stream, name="offboard-keepalive", daemon=True)
        helper.start()
        try:
            fresh_setpoint()
            self._action.set_offboard()
            fresh_setpoint()
            self._action.arm()
        finally:
            done.set()
            helper.join(timeout=2.0)
        if failure:
            raise LinkError(f"the setpoint stream failed while entering offboard: {failure[0]!r}") from failure[0]

    def send_attitude(self, f_newton: float, eta_d_nwu, t_ms: int) -> float:
        """SET_ATTITUDE_TARGET: q (NED/FRD) of eta_d, thrust f / thrust_max clipped to 0..1,
        body rates ignored. Returns the normalised thrust sent. ValueError on non-finite input."""
        eta = np.asarray(eta_d_nwu, dtype=float)
        if eta.shape != (3,) or not (np.all(np.isfinite(eta)) and math.isfinite(f_newton)):
            raise ValueError(f"refusing to send a non-finite attitude setpoint f={f_newton!r} eta_d={eta_d_nwu!r}")
        q = frames.attitude_nwu_to_ned_quaternion(eta)
        thrust = frames.thrust_to_normalized(float(f_newton), self.vehicle.thrust_max)
        t = self._t
        t.send(t.mav.set_attitude_target_encode(
            int(t_ms) & 0xFFFFFFFF, t.sysid, AUTOPILOT_COMPONENT, ATTITUDE_IGNORE_BODY_RATES,
            [float(c) for c in q], 0.0, 0.0, 0.0, thrust))
        return thrust

    def send_torque(self, tau_flu, f_newton: float, t_ms: int) -> tuple[np.ndarray, float]:
        """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] = tau (FRD) / torque_max clipped
        to -1..1, controls[3] = f / thrust_max clipped to 0..1; time_usec = t_ms * 1000.
        Returns (normalised FRD torques, normalised thrust) as sent."""
        tau = np.asarray(tau_flu, dtype=float)
        if tau.shape != (3,) or not (np.all(np.isfinite(tau)) and math.isfinite(f_newton)):
            raise ValueError(f"refusing to send a non-finite torque setpoint tau={tau_flu!r} f={f_newton!r}")
        u = np.clip(frames.vec_nwu_to_ned(tau) / np.asarray(self.vehicle.torque_max, dtype=float), -1.0, 1.0)
        thrust = frames.thrust_to_normalized(float(f_newton), self.vehicle.thrust_max)
        controls = [float(u[0]), float(u[1]), float(u[2]), thrust, 0.0, 0.0, 0.0, 0.0]
        t = self._t
        t.send(t.mav.set_actuator_control_target_encode(
            int(t_ms) * 1000, 0, t.sysid, AUTOPILOT_COMPONENT, controls))
        return u, thrust
