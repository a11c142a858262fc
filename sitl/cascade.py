"""PX4's multicopter attitude cascade, as the SITL runs it for sitl.attitude_control = "px4".

What PX4 does with SET_ATTITUDE_TARGET in offboard (mc_att_control AttitudeControl::update,
mc_rate_control RateControl::update; docs/sitl.md cites the versions read):

1. attitude loop (IMU_INTEG_RATE, 200 Hz): the quaternion error to the setpoint, with yaw
   deprioritised (MC_YAW_WEIGHT: the tilt is corrected first, then a fraction of the yaw), times
   MC_*_P gives a body-rate setpoint, clipped to MC_*RATE_MAX;
2. rate loop (IMU_GYRO_RATEMAX, 400 Hz): PID on the body rates with the D term on the low-passed
   angular acceleration (IMU_DGYRO_CUTOFF), the integral clipped (MC_*_INT_LIM), frozen on the
   ground and while the output saturates, scaled by MC_*RATE_K; the yaw output low-passed
   (MC_YAW_TQ_CUTOFF); the result is PX4's normalised torque, clipped to -1..1;
3. the "mixer": torque = u * accel_per_unit * J (config J), i.e. the angular acceleration the
   same command gives on the airframe PX4's defaults are tuned for (sitl.px4.accel_per_unit).

Everything runs on the paper frame's body axes (FLU) and the true attitude and rates: the
autopilot's own gyro is far better than the telemetry the companion gets (sitl/effects.py).
PX4's newer attitude reference model (MC_REF_W_N) is not modelled.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from twdrone_mav.model.dynamics import matvec, psi_matrix


@njit(cache=True)
def quat_from_euler(eta):
    """Unit quaternion [w, x, y, z] of R = Rz(psi) Ry(theta) Rx(phi), eta = [psi, theta, phi]."""
    cy, sy = math.cos(0.5 * eta[0]), math.sin(0.5 * eta[0])
    cp, sp = math.cos(0.5 * eta[1]), math.sin(0.5 * eta[1])
    cr, sr = math.cos(0.5 * eta[2]), math.sin(0.5 * eta[2])
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@njit(cache=True)
def qmul(a, b):
    return np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                     a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                     a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                     a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


@njit(cache=True)
def qinv(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


@njit(cache=True)
def qzaxis(q):
    """Third column of the rotation matrix of q (the body z axis in the world frame)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array([2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z])


@njit(cache=True)
def dot(a, b):
    out = 0.0
    for i in range(len(a)):
        out += a[i] * b[i]
    return out


@njit(cache=True)
def canonical(q):
    """q or -q, whichever has w >= 0 (the same rotation, the short way round)."""
    if q[0] < 0.0 or (q[0] == 0.0 and (q[1] < 0.0 or (q[1] == 0.0 and (q[2] < 0.0 or (q[2] == 0.0 and q[3] < 0.0))))):
        return -q
    return q


@njit(cache=True)
def attitude_rate_setpoint(eta, eta_d, gain, yaw_weight, rate_max):
    """PX4 AttitudeControl::update: body-rate setpoint (3,) [roll, pitch, yaw] rad/s.

    gain: [MC_ROLL_P, MC_PITCH_P, MC_YAW_P]; rate_max: rad/s per axis.
    """
    q = quat_from_euler(eta)
    qd = quat_from_euler(eta_d)
    e_z = qzaxis(q)
    e_z_d = qzaxis(qd)
    # the shortest rotation taking the thrust axis to the desired one (world frame), then q
    cr = np.array([e_z[1] * e_z_d[2] - e_z[2] * e_z_d[1], e_z[2] * e_z_d[0] - e_z[0] * e_z_d[2],
                   e_z[0] * e_z_d[1] - e_z[1] * e_z_d[0]])
    c = dot(e_z, e_z_d)
    if math.sqrt(dot(cr, cr)) < 1e-5 and c < 0.0:
        qd_red = qd  # opposite thrust directions: full attitude control
    else:
        qd_red = np.array([c + math.sqrt(dot(e_z, e_z) * dot(e_z_d, e_z_d)), cr[0], cr[1], cr[2]])
        qd_red = qmul(qd_red / math.sqrt(dot(qd_red, qd_red)), q)
    # the remaining yaw rotation, scaled by the yaw weight
    qd_dyaw = canonical(qmul(qinv(qd_red), qd))
    w = min(max(qd_dyaw[0], -1.0), 1.0)
    z = min(max(qd_dyaw[3], -1.0), 1.0)
    qd_w = qmul(qd_red, np.array([math.cos(yaw_weight * math.acos(w)), 0.0, 0.0,
                                  math.sin(yaw_weight * math.asin(z))]))
    qe = canonical(qmul(qinv(q), qd_w))
    k = gain.copy()
    if yaw_weight > 1e-4:
        k[2] /= yaw_weight  # setProportionalGain: compensate the yaw weight's rescaling
    out = np.empty(3)
    for i in range(3):
        out[i] = min(max(2.0 * qe[i + 1] * k[i], -rate_max[i]), rate_max[i])
    return out


def _lowpass_alpha(cutoff_hz, dt):
    """First-order low-pass coefficient for a sample period dt (1 = no filter)."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (rc + dt)


class Px4Cascade:
    """Attitude loop + rate loop on the plant steps; `torque(plant, eta_d)` every plant step."""

    def __init__(self, cfg):
        p = cfg.sitl.px4
        self.dt = cfg.sitl.plant_dt
        self.gain = np.array(p.att_p, dtype=float)
        self.yaw_weight = p.yaw_weight
        self.rate_max = np.radians(np.array(p.rate_max, dtype=float))
        k = np.array(p.rate_k, dtype=float)
        self.kp = k * np.array(p.rate_p)
        self.ki = k * np.array(p.rate_i)
        self.kd = k * np.array(p.rate_d)
        self.kff = np.array(p.rate_ff, dtype=float)
        self.int_lim = np.array(p.int_lim, dtype=float)
        self.att_period = 1.0 / p.attitude_hz
        self.rate_period = 1.0 / p.rate_hz
        self.dgyro_cutoff = p.dgyro_cutoff
        self.yaw_cutoff = p.yaw_torque_cutoff
        # normalised torque -> N m: the reference airframe's angular acceleration on this inertia
        self.torque_per_unit = np.array(p.accel_per_unit) * np.array(cfg.vehicle.J)
        self.reset()
        # compile (or load from numba's cache) now: at the first armed step a lockstep client
        # would wait for it
        attitude_rate_setpoint(np.zeros(3), np.zeros(3), self.gain, self.yaw_weight, self.rate_max)

    def reset(self):
        """Arming: integrators, filters and schedules start afresh."""
        self.rate_int = np.zeros(3)
        self.rate_sp = np.zeros(3)
        self.u = np.zeros(3)
        self.accel = np.zeros(3)
        self.prev_rate = None
        self.yaw_u = 0.0
        self.next_att = -math.inf
        self.next_rate = -math.inf
        self.last_rate_t = None

    def torque(self, plant, eta_d):
        """Body torque (FLU, N m) for this plant step, updating whichever loop is due."""
        t = plant.steps * self.dt
        x = plant.x
        if t >= self.next_att - 1e-12:
            self.rate_sp = attitude_rate_setpoint(x[3:6].copy(), np.asarray(eta_d, dtype=float),
                                                  self.gain, self.yaw_weight, self.rate_max)
            self.next_att = max(self.next_att + self.att_period, t + 0.5 * self.att_period) \
                if math.isfinite(self.next_att) else t + self.att_period
        if t >= self.next_rate - 1e-12:
            rate = matvec(psi_matrix(x[3:6]), x[9:12])
            self._rate_step(rate, t, plant.on_ground)
            self.next_rate = max(self.next_rate + self.rate_period, t + 0.5 * self.rate_period) \
                if math.isfinite(self.next_rate) else t + self.rate_period
        return self.u * self.torque_per_unit

    def _rate_step(self, rate, t, landed):
        """PX4 RateControl::update and updateIntegral, then the yaw low-pass and the clip."""
        h = self.rate_period if self.last_rate_t is None else t - self.last_rate_t
        self.last_rate_t = t
        if self.prev_rate is not None and h > 0.0:
            a = _lowpass_alpha(self.dgyro_cutoff, h)
            self.accel = self.accel + a * ((rate - self.prev_rate) / h - self.accel)
        self.prev_rate = rate
        err = self.rate_sp - rate
        u = self.kp * err + self.rate_int - self.kd * self.accel + self.kff * self.rate_sp
        if not landed:
            for i in range(3):
                e = err[i]
                if self.u[i] >= 1.0:     # saturated: do not wind up further
                    e = min(e, 0.0)
                elif self.u[i] <= -1.0:
                    e = max(e, 0.0)
                i_factor = max(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
                r = self.rate_int[i] + i_factor * self.ki[i] * e * h
                self.rate_int[i] = min(max(r, -self.int_lim[i]), self.int_lim[i])
        self.yaw_u += _lowpass_alpha(self.yaw_cutoff, h) * (u[2] - self.yaw_u)
        u[2] = self.yaw_u
        self.u = np.clip(u, -1.0, 1.0)
