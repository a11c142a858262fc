"""The realistic profile's effects on the plant (docs/sitl.md): what the paper's plant leaves out.

Each effect is a small object with its own test against first principles (tests/test_sitl_effects.py):

- `Actuators`: saturation, the thrust scale (thrust made per unit commanded) and a first-order lag
  of thrust and torque (motor spin-up), discretised exactly for an input held over a step;
- `ground_drag`: rolling resistance (Coulomb: at most c N / 2 against each wheel's rolling,
  holding the vehicle at rest unless the drive exceeds it) and viscous wheel drag, on the ground:
  along the heading, and against turning (the wheels roll opposite ways when it turns in place);
- `Wind`: a steady air velocity plus Ornstein-Uhlenbeck gusts (exact discretisation, started in
  its stationary distribution); the body's quadratic drag in the relative air stream;
- `Estimator`: the telemetry the autopilot reports: the true state `delay` ago plus white
  Gaussian noise, one draw per plant step that telemetry is read at.

`Effects` combines them for the plant (sitl/plant.py calls `forces`, `record` and `telemetry`).
Everything random comes from numpy generators seeded with (sitl.seed, stream), so a lockstep run
is reproducible bit for bit. The autopilot's attitude loop is in sitl/cascade.py.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from twdrone_mav.model.dynamics import coriolis_matrix, psi_matrix, rotation

WIND_STREAM, NOISE_STREAM = 1, 2
GUST_BLOCK = 4096  # gust innovations drawn at a time


class Actuators:
    """Commanded (f, tau) -> delivered: clip to the limits, scale the thrust, first-order lag.

    `f`, `tau` are the lag's state at the end of the last step; `apply` returns the lag's mean
    over the step (what the plant holds over it), so the impulse delivered is exact.
    """

    def __init__(self, thrust_max, torque_max, tau_s, thrust_scale, dt):
        self.thrust_max = float(thrust_max)
        self.torque_max = np.asarray(torque_max, dtype=float)
        self.thrust_scale = float(thrust_scale)
        # for u held over dt: x_end = x + alpha (u - x), alpha = 1 - exp(-dt / tau), and the
        # mean over the step is x + beta (u - x), beta = 1 - (tau / dt) alpha
        self.alpha = 1.0 - math.exp(-dt / tau_s) if tau_s > 0 else 1.0
        self.beta = 1.0 - tau_s / dt * self.alpha if tau_s > 0 else 1.0
        self.f = 0.0
        self.tau = np.zeros(3)

    def apply(self, f_cmd, tau_cmd):
        f = min(max(float(f_cmd), 0.0), self.thrust_max) * self.thrust_scale
        tau = np.clip(np.asarray(tau_cmd, dtype=float), -self.torque_max, self.torque_max)
        f_mean = self.f + self.beta * (f - self.f)
        tau_mean = self.tau + self.beta * (tau - self.tau)
        self.f += self.alpha * (f - self.f)
        self.tau = self.tau + self.alpha * (tau - self.tau)
        return f_mean, tau_mean


def ground_drag(x, force, tau, m, g, J, l, c_rr, b, h):
    """(world-frame force (3,), world-z torque) of rolling resistance and wheel drag on the ground.

    Each wheel (l / 2 either side of the CoG along the axle) carries half the normal load and
    rolls at v +- (l / 2) psi_dot: its Coulomb force is at most c N / 2 against its own rolling,
    its viscous drag b / 2 times its speed. So a vehicle coasting straight decelerates at
    c g + b v / m, and one turning in place (the wheels rolling opposite ways) feels a yaw torque
    c N l / 2 and no force. While a wheel can be stopped within this step h it sticks: the pair
    then exerts the force and torque that stop the vehicle's speed and yaw rate within the step
    (capped), so a vehicle at rest stays at rest unless the drive exceeds the cap.

    force: every other force on the body (thrust, wind; gravity excluded), world frame; tau: the
    body torque (FLU) delivered this step; J: the inertia's diagonal.
    """
    c, s = math.cos(x[3]), math.sin(x[3])
    v, yaw_rate = c * x[6] + s * x[7], x[9]
    normal = max(m * g - force[2], 0.0)
    viscous_f, viscous_t = -b * v, -b * l * l / 4.0 * yaw_rate
    # on the ground (roll 0) the mass matrix's yaw row is (Jx sin^2 + Jz cos^2, 0, ..): a world-z
    # torque T is the generalized force (T, 0), so 1 / that is the yaw rate's gain per torque
    sth, cth = math.sin(x[4]), math.cos(x[4])
    per_torque = 1.0 / (J[0] * sth * sth + J[2] * cth * cth)
    drive = -sth * tau[0] + cth * tau[2] - coriolis_matrix(x[3:6], x[9:12], J)[0] @ x[9:12]
    yaw_acc = per_torque * drive          # without any drag
    # what stops speed and yaw rate within the step, split between the wheels
    stop_f = -(c * force[0] + s * force[1] + viscous_f + m * v / h)
    stop_t = -(viscous_t + (yaw_rate / h + yaw_acc) / per_torque)
    cap = 0.5 * c_rr * normal
    wheels = ((v + 0.5 * l * yaw_rate, 0.5 * stop_f + stop_t / l),    # right (-y)
              (v - 0.5 * l * yaw_rate, 0.5 * stop_f - stop_t / l))    # left (+y)
    one_step = cap * h * (1.0 / m + l * l / 4.0 * per_torque)   # speed the cap changes in a step
    sticks = all(abs(want) <= cap for _, want in wheels)
    right, left = (want if sticks or abs(speed) <= one_step else -math.copysign(cap, speed)
                   for speed, want in wheels)
    right, left = (min(max(f, -cap), cap) for f in (right, left))
    along = viscous_f + right + left
    return np.array([along * c, along * s, 0.0]), viscous_t + 0.5 * l * (right - left)


class Wind:
    """Air velocity (world frame): steady + Ornstein-Uhlenbeck gusts with std `gust_std` per axis
    and correlation time `tau`: g_{n+1} = a g_n + sqrt(1 - a^2) std xi_n, a = exp(-dt / tau)."""

    def __init__(self, steady, gust_std, tau, dt, seed):
        self.steady = np.asarray(steady, dtype=float)
        self.std = np.asarray(gust_std, dtype=float)
        self.a = math.exp(-dt / tau)
        self.b = math.sqrt(1.0 - self.a * self.a) * self.std
        self.rng = np.random.default_rng([seed, WIND_STREAM])
        self.gust = self.std * self.rng.standard_normal(3)  # stationary from the start
        self._xi = np.empty((0, 3))
        self._i = 0

    def velocity(self):
        return self.steady + self.gust

    def advance(self):
        if self._i >= len(self._xi):
            self._xi = self.rng.standard_normal((GUST_BLOCK, 3))
            self._i = 0
        self.gust = self.a * self.gust + self.b * self._xi[self._i]
        self._i += 1


def air_drag(velocity, wind, rho, drag_area):
    """Quadratic drag (3,) of the body in the air stream: 1/2 rho CdA |w - v| (w - v)."""
    rel = wind - velocity
    return 0.5 * rho * drag_area * math.sqrt(rel @ rel) * rel


class Estimator:
    """Telemetry as the autopilot's estimator reports it: the true (state, body rates) `delay`
    steps ago, plus noise. Before `delay` steps have run it reports the first state."""

    def __init__(self, delay_steps, std_pos, std_vel, std_att, std_rate, seed):
        self.delay = int(delay_steps)
        self.history = collections.deque(maxlen=self.delay + 1)
        self.std_x = np.array([std_pos] * 3 + [std_att] * 3 + [std_vel] * 3 + [0.0] * 3)
        self.std_rate = float(std_rate)
        self.rng = np.random.default_rng([seed, NOISE_STREAM])
        self._cache = (-1, None)

    def record(self, x, rates):
        self.history.append((x.copy(), rates.copy()))

    def read(self, step):
        """(state, rates) for the telemetry sent at plant step `step` (one noise draw per step)."""
        if self._cache[0] == step:
            return self._cache[1][0].copy(), self._cache[1][1].copy()
        x, rates = self.history[0]
        noise = self.rng.standard_normal(15)
        x = x + self.std_x * noise[:12]
        rates = rates + self.std_rate * noise[12:]
        # the estimator's eta_dot is the one its (noisy) body rates imply
        x[9:12] = _eta_dot(x[3:6], rates)
        self._cache = (step, (x, rates))
        return x.copy(), rates.copy()


def _eta_dot(eta, rates):
    if abs(math.cos(eta[1])) < 1e-6:  # Psi is singular at theta = +-pi/2
        return np.zeros(3)
    return np.linalg.solve(psi_matrix(eta), rates)


class Effects:
    """The [sitl] effects for one plant; `make_effects(cfg)` builds it (None when all are off)."""

    def __init__(self, cfg, dt):
        s, v = cfg.sitl, cfg.vehicle
        self.actuators = Actuators(v.thrust_max, v.torque_max, s.motor_tau, s.thrust_scale, dt)
        self.wind = Wind(s.wind, s.gust_std, s.gust_tau, dt, s.seed)
        self.rho_cda = (s.air_density, s.drag_area)
        self.c_rr, self.wheel_drag, self.axle = s.rolling_resistance, s.wheel_drag, v.l
        self.estimator = Estimator(int(round(s.telemetry_delay / dt)), s.position_noise,
                                   s.velocity_noise, s.attitude_noise, s.rate_noise, s.seed)
        self.dt = dt

    def start(self, plant):
        self.estimator.record(plant.x, plant.body_rates())

    def forces(self, plant, f_cmd, tau_cmd):
        """(thrust, torque, external force) for this plant step."""
        f, tau = self.actuators.apply(f_cmd, tau_cmd)
        x = plant.x
        f_ext = np.zeros(3)
        if self.rho_cda[1] > 0.0:
            f_ext += air_drag(x[6:9], self.wind.velocity(), *self.rho_cda)
        self.wind.advance()
        if plant.on_ground and (self.c_rr > 0.0 or self.wheel_drag > 0.0):
            R = rotation(x[3:6])
            drag, yaw_torque = ground_drag(x, f * R[:, 2] + f_ext, tau, plant.m, plant.g,
                                           plant.J, self.axle, self.c_rr, self.wheel_drag, self.dt)
            f_ext += drag
            tau = tau + R[2] * yaw_torque   # the world-z torque in the body frame: R^T e_z T
        return f, tau, f_ext

    def record(self, plant):
        self.estimator.record(plant.x, plant.body_rates())

    def telemetry(self, plant):
        return self.estimator.read(plant.steps)


def true_vehicle(cfg):
    """The vehicle the plant simulates: the config's, with sitl.mass_scale and inertia_scale."""
    v, s = cfg.vehicle, cfg.sitl
    return dataclasses.replace(v, m=v.m * s.mass_scale, J=tuple(j * s.inertia_scale for j in v.J))


def make_effects(cfg, dt=None):
    """Effects for cfg's [sitl], or None when every effect is off (the paper's plant exactly)."""
    s = cfg.sitl
    off = (s.motor_tau == 0.0 and s.thrust_scale == 1.0 and s.rolling_resistance == 0.0
           and s.wheel_drag == 0.0 and s.drag_area == 0.0 and s.telemetry_delay == 0.0
           and s.position_noise == 0.0 and s.velocity_noise == 0.0 and s.attitude_noise == 0.0
           and s.rate_noise == 0.0)
    return None if off else Effects(cfg, s.plant_dt if dt is None else dt)
