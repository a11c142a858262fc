"""What leaves the control loop: the setpoint of each cycle, as attitude or as torque.

`Output.fly(f, eta_d, x, t_vehicle)` sends one cycle's command: an attitude setpoint, or with
`link.output = "torque"` the attitude law's torque — in lockstep one per vehicle step until the
next cycle (each on that step's state), in real time handed to the torque thread
(`torque_loop`, at link.torque_rate_hz on the latest state, carried forward to the moment the
torque acts through the accelerations the law asked for since it was received:
model.attitude.predict_attitude; off with link.latency_compensation = false). Thrust goes out
as f / model.thrust_scale, so the vehicle makes the f the planner chose.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from ..errors import LinkError
from ..evidence.record import CommandRecord, vec
from ..evidence.stats import p50_p99_max, rounded
from ..evidence.streaming import Quantiles
from ..model.attitude import attitude_torque, closed_loop_accel, predict_attitude, torque_for_accel
from . import decisions

LOCKSTEP_STEP_TIMEOUT_S = 5.0


def wire_thrust(f: float, thrust_scale: float, thrust_max: float) -> float:
    """The thrust (N) the vehicle is asked for when the planner chose f: f / model.thrust_scale,
    so that the vehicle makes f, within what the wire carries (0..vehicle.thrust_max)."""
    return min(max(f / thrust_scale, 0.0), thrust_max)


class Output:
    """The loop's sending side. stop, silent: events the loop sets (the run ended; the pilot has
    the vehicle, so nothing more goes out)."""

    def __init__(self, cfg, link, lockstep: bool, stop: threading.Event, silent: threading.Event):
        self.cfg, self.link, self.lockstep = cfg, link, lockstep
        self.torque = cfg.link.output == "torque"
        self.sub_steps = max(1, int(round(cfg.planner.dt * cfg.link.torque_rate_hz))) if self.torque else 1
        self.J = np.asarray(cfg.vehicle.J, dtype=float)
        self.k_eta = np.asarray(cfg.attitude.k_eta, dtype=float)
        self.k_eta_dot = np.asarray(cfg.attitude.k_eta_dot, dtype=float)
        self._stop, self._silent = stop, silent
        self.setpoint = (0.0, np.zeros(3))          # (f, eta_d) for the real-time torque thread
        self.setpoint_lock = threading.Lock()
        # the torque thread's last accelerations asked for (oldest first), as far back as a
        # state it still flies on can be (link.telemetry_timeout), for predict_attitude
        n = int(cfg.link.telemetry_timeout * cfg.link.torque_rate_hz) + 2 if self.torque else 1
        self._sent_t = np.full(n, -np.inf)
        self._sent_a = np.zeros((n, 3))
        self.predict = cfg.link.latency_compensation
        self.state_age_ms = Quantiles()   # of the states flown on, the whole run's
        if self.torque:   # compile (or load) the law's kernels now, not in the first ticks
            z = np.zeros(3)
            predict_attitude(z, z, 0.0, 0.0, self._sent_t, self._sent_a)
            torque_for_accel(z, z, closed_loop_accel(z, z, z, z, self.k_eta, self.k_eta_dot), self.J)

    def command_record(self, f, eta_d, tau) -> CommandRecord:
        """What the record says was sent; thrust_norm: the normalised thrust on the wire."""
        thrust_max = self.cfg.vehicle.thrust_max
        norm = wire_thrust(f, self.cfg.model.thrust_scale, thrust_max) / thrust_max
        return CommandRecord(f=f, eta_d=vec(eta_d), tau=None if tau is None else vec(tau),
                             thrust_norm=norm)

    def fly(self, f, eta_d, x, t_vehicle):
        """This cycle's output. Returns (the last torque sent, or None; the stamp of the last
        state flown on: the next lockstep wait is for a newer one)."""
        tau = self.send(f, eta_d, x, t_vehicle)
        if self.torque and self.lockstep:
            for _ in range(1, self.sub_steps):
                sample = self.link.wait_state_after(t_vehicle, timeout=LOCKSTEP_STEP_TIMEOUT_S)
                x, t_vehicle = sample.x, sample.t_vehicle
                tau = self.send(f, eta_d, x, t_vehicle)
        return tau, t_vehicle

    def send(self, f, eta_d, x, t_vehicle):
        """Send one setpoint: the attitude, or (lockstep) the torque the attitude law makes on x;
        real time with output = torque hands it to the torque thread. Returns the torque sent."""
        if not self.torque:
            self.link.send_attitude(f / self.cfg.model.thrust_scale, eta_d, t_ms(t_vehicle))
            return None
        if not self.lockstep:
            with self.setpoint_lock:
                self.setpoint = (f, eta_d.copy())
            return None
        tau = self.torque_on(x, f, eta_d)
        self.link.send_torque(tau, f / self.cfg.model.thrust_scale, int(t_vehicle * 1e3))
        return tau

    def torque_on(self, x, f, eta_d):
        if x is None or not np.all(np.isfinite(x)):
            return np.zeros(3)
        return attitude_torque(x[3:6].copy(), x[9:12].copy(), eta_d, np.zeros(3), self.J,
                               self.k_eta, self.k_eta_dot)

    def torque_now(self, x, eta_d, t_received: float, now: float):
        """Real time: the law's torque on x carried forward from its receipt to now (no torque on
        an invalid or missing x: zero); the acceleration it asks for is remembered for the next ones."""
        a = np.zeros(3)
        tau = np.zeros(3)
        if x is not None and np.all(np.isfinite(x)):
            eta, eta_dot = x[3:6].copy(), x[9:12].copy()
            if self.predict:
                eta, eta_dot = predict_attitude(eta, eta_dot, t_received, now, self._sent_t, self._sent_a)
            a = closed_loop_accel(eta, eta_dot, eta_d, np.zeros(3), self.k_eta, self.k_eta_dot)
            tau = torque_for_accel(eta, eta_dot, a, self.J)   # the law's torque for that a
            self.state_age_ms.add(1e3 * (now - t_received))
        self._sent_t[:-1], self._sent_a[:-1] = self._sent_t[1:], self._sent_a[1:]
        self._sent_t[-1], self._sent_a[-1] = now, a
        return tau

    def age_summary(self) -> dict | None:
        """{p50, p99, max} of the flown states' ages at the torque (ms)."""
        if not self.state_age_ms:
            return None
        return {**rounded(p50_p99_max(self.state_age_ms)), "predicted": self.predict}

    def torque_loop(self):
        """Real time, output = torque: the attitude law at link.torque_rate_hz on the latest state."""
        period = 1.0 / self.cfg.link.torque_rate_hz
        deadline = time.monotonic()
        while not self._stop.is_set():
            sleep_until(deadline)
            deadline += period
            sample = self.link.latest_state()
            with self.setpoint_lock:
                f, eta_d = self.setpoint
            problem = decisions.safety_problem(sample.valid, sample.x,
                                               time.monotonic() - sample.t_received,
                                               self.cfg.link.telemetry_timeout)
            x = None if problem else sample.x   # no torque on a stale or invalid state
            if self._silent.is_set():
                return   # the pilot took the vehicle: nothing more goes out
            tau = self.torque_now(x, eta_d, sample.t_received, time.monotonic())
            try:
                self.link.send_torque(tau, f / self.cfg.model.thrust_scale, t_ms(sample.t_vehicle))
            except (LinkError, ValueError):
                pass  # the control thread sees the same link failure and handles it
            if time.monotonic() > deadline + period:
                deadline = time.monotonic()


def sleep_until(deadline: float) -> float:
    now = time.monotonic()
    if deadline > now:
        time.sleep(deadline - now)
        now = time.monotonic()
    return now


def t_ms(t_vehicle) -> int:
    """A setpoint's time_boot_ms from the vehicle stamp it answers (0 when there is none)."""
    return int(max(t_vehicle, 0.0) * 1e3) if math.isfinite(t_vehicle) else 0
