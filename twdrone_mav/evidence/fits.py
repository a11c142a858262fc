"""Identify's fits: pure functions over a log's arrays (no reading, no printing: tools/identify.py).

The arrays are those of tools/identify.py `log_arrays`: t (N,) vehicle time, x (N, 12) the
measured state, eta_d (N, 3) and f (N,) the commands on the wire, airborne (N,). Each fit returns
its estimate or, refused, a reason string naming what it lacked:

- `identify_attitude`, per attitude axis (eta = [psi, theta, phi]): the planner's second-order
  model eta_dd = -k_eta (eta - eta_d(t - delay)) - k_eta_dot eta_dot, with the command held over
  each cycle. Fitted by simulation error: from the measured state at every other cycle, the
  model is run WINDOW cycles ahead through the logged commands and compared with the measured
  angle; the goodness of fit is R^2 against "the angle stays where it was" over the same
  windows. One delay for all axes (the telemetry's age and the vehicle's lag are common to
  them), searched on a grid and refined; k_eta, k_eta_dot per axis by Nelder-Mead in log space
  from the best of a coarse grid. The model's angular acceleration is limited to
  vehicle.torque_max / J (the torque limit: large steps saturate, and a linear fit would read
  that as softer gains). Roll is fitted in flight only (the ground holds it at 0);
- `identify_thrust` (in flight): over windows of THRUST_WINDOW cycles, the change of vertical
  velocity plus g t is regressed on the integral of thrust_norm * thrust_max * cos(theta)
  cos(phi) / m (the config's m: a mass error shows up as a scale), with its own delay searched on
  a grid; R^2 is against "the vertical velocity does not change";
- `identify_ground` (on the wheels, moving): over windows of THRUST_WINDOW cycles, the impulse
  along the heading that the thrust does not explain, m dv - f cos(phi) sin(theta) dt (the
  identified thrust scale, the config's m), regressed on -N (sign(v_r) + sign(v_l)) / 2 dt (each
  wheel's rolling, v +- l / 2 psi_dot) and -v dt (N = m g - f cos(theta) cos(phi), the normal
  load): the rolling-resistance coefficient and the wheel drag
  (N s/m), as the SITL's plant models them (sitl/effects.py ground_drag); R^2 against "nothing
  unexplained";
- `identify_air_drag` (in flight): the horizontal impulse the thrust does not explain, regressed
  on -|v| v dt per axis plus a steady force per axis (an unknown wind): 1/2 rho CdA, given as
  drag_area at sitl.air_density.

An axis whose command hardly moves (range below MIN_RANGE) or whose fit explains too little
(R^2 below MIN_R2) is refused, by name; so is the thrust scale without enough flight, and the
air drag without MIN_DRAG_WINDOWS separate windows in flight whose velocity spans MIN_DRAG_SPAN.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..planner.planner import expm2

AXES = ("psi", "theta", "phi")
AXIS_NAMES = {"psi": "yaw", "theta": "pitch", "phi": "roll"}
WINDOW = 20               # cycles each attitude prediction runs ahead
STRIDE = 2                # cycles between window starts
THRUST_WINDOW = 10        # cycles per vertical-velocity window
MIN_RANGE = math.radians(2.0)   # rad: an axis's command must span at least this (5..95 %)
MIN_R2 = 0.5
MIN_OMEGA = 1.0           # rad/s: a fitted sqrt(k_eta) below this is no attitude loop (it drifts)
MIN_FLIGHT_WINDOWS = 5
AIRBORNE_Z = 0.03         # m: measured altitude above which a sample counts as in flight
DELAYS = np.arange(0.0, 0.1501, 0.01)


def contiguous_starts(t, dt, length, ok=None):
    """Start indices n of windows [n, n + length] of evenly spaced samples (and ok[n..n+length])."""
    n = len(t)
    even = np.abs(np.diff(t) - dt) < 0.25 * dt
    starts = []
    for i in range(0, n - length, 1):
        if even[i:i + length].all() and (ok is None or ok[i:i + length + 1].all()):
            starts.append(i)
    return np.array(starts, dtype=np.int64)


# ----------------------------------------------------------------------------- attitude
@njit(cache=True)
def window_errors(angle, rate, command, starts, window, sub, j, A, a_max):
    """(SSE of the model's predicted angle, SS of "it stays put") over the windows.

    The model runs in `sub` steps per cycle (A: its exact transition over one), the input of
    step q being the command of the cycle j steps earlier (the delay); its angular acceleration
    is limited to +-a_max (the vehicle's torque limit): where -k e - kd e_dot would exceed it,
    the step is taken at the limit instead.
    """
    sse = 0.0
    ss0 = 0.0
    h = 1.0 / sub  # in cycles; A, the acceleration limit and the rates are per cycle^2 below
    for s in starts:
        e0 = angle[s]
        e1 = rate[s]
        for c in range(window):
            n = s + c
            for q in range(sub):
                idx = (n * sub + q - j) // sub
                u = command[max(idx, 0)]
                acc = A[2] * (e0 - u) + A[3] * e1  # -k e - kd e_dot (per cycle^2)
                if acc > a_max or acc < -a_max:
                    sat = a_max if acc > 0.0 else -a_max
                    e0 += e1 * h + 0.5 * sat * h * h
                    e1 += sat * h
                else:
                    a = e0 - u
                    e0 = A[4] * a + A[5] * e1 + u
                    e1 = A[6] * a + A[7] * e1
            d = e0 - angle[n + 1]
            sse += d * d
            d0 = angle[s] - angle[n + 1]
            ss0 += d0 * d0
    return sse, ss0


SUB = 20  # model steps per cycle (1 ms at 50 Hz)


def attitude_cost(params, angle, rate, command, starts, dt, delay, a_max):
    """Windowed (SSE, SS0) for params = [log k, log kd]; time in cycles inside the kernel."""
    k, kd = math.exp(params[0]), math.exp(params[1])
    kc, kdc = k * dt * dt, kd * dt  # per cycle^2, per cycle
    T = expm2(np.array([[0.0, 1.0], [-kc, -kdc]]) / SUB).ravel()
    A = np.array([0.0, 0.0, -kc, -kdc, T[0], T[1], T[2], T[3]])
    j = int(round(delay / dt * SUB))
    return window_errors(angle, rate * dt, command, starts, WINDOW, SUB, j, A, a_max * dt * dt)


def nelder_mead(fun, x0, step=0.5, iters=200, tol=1e-9):
    """Minimise fun over R^n (small n) by Nelder-Mead; returns (x, f(x))."""
    n = len(x0)
    pts = [np.array(x0, dtype=float)]
    for i in range(n):
        p = np.array(x0, dtype=float)
        p[i] += step
        pts.append(p)
    vals = [fun(p) for p in pts]
    for _ in range(iters):
        order = np.argsort(vals)
        pts = [pts[i] for i in order]
        vals = [vals[i] for i in order]
        if abs(vals[-1] - vals[0]) <= tol * (abs(vals[0]) + 1e-300):
            break
        centroid = np.mean(pts[:-1], axis=0)
        xr = centroid + (centroid - pts[-1])
        fr = fun(xr)
        if fr < vals[0]:
            xe = centroid + 2.0 * (centroid - pts[-1])
            fe = fun(xe)
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = centroid + 0.5 * (pts[-1] - centroid)
            fc = fun(xc)
            if fc < vals[-1]:
                pts[-1], vals[-1] = xc, fc
            else:
                for i in range(1, len(pts)):
                    pts[i] = pts[0] + 0.5 * (pts[i] - pts[0])
                    vals[i] = fun(pts[i])
    best = int(np.argmin(vals))
    return pts[best], vals[best]


def fit_axis(angle, rate, command, starts, dt, delay, a_max=math.inf):
    """Best (k, kd, R^2) of one axis for a given delay."""
    def cost(p):
        return attitude_cost(p, angle, rate, command, starts, dt, delay, a_max)[0]
    grid = [(math.log(w * w), math.log(2.0 * z * w)) for w in (2.0, 4.0, 8.0, 16.0, 32.0)
            for z in (0.4, 0.7, 1.0, 1.5, 2.5)]
    x0 = min(grid, key=cost)
    p, sse = nelder_mead(cost, x0)
    ss0 = attitude_cost(p, angle, rate, command, starts, dt, delay, a_max)[1]
    return math.exp(p[0]), math.exp(p[1]), 1.0 - sse / ss0 if ss0 > 0 else -math.inf


def axis_signals(x, eta_d, i):
    """(angle, rate, command) of axis i; yaw unwrapped, its command brought within pi of it."""
    angle = x[:, 3 + i].copy()
    command = eta_d[:, i].copy()
    if i == 0:
        angle = np.unwrap(angle)
        command = angle + np.angle(np.exp(1j * (command - angle)))
    return angle, x[:, 9 + i].copy(), command


def identify_attitude(t, x, eta_d, dt, a_max=(math.inf,) * 3, airborne=None, ground_axes=("psi", "theta")):
    """{axis: (k, kd, r2) or reason string}, and the common delay (None when no axis is usable).
    a_max: the angular-acceleration limit per eta axis (rad/s^2); ground_axes: the axes the
    attitude law also moves on the ground (the two-wheeled drone's yaw and pitch; none for a
    multicopter's log), fitted wherever the contact does not change; the others in flight only."""
    if airborne is None:
        airborne = x[:, 2] > AIRBORNE_Z
    contact_steady = np.concatenate([[True], airborne[1:] == airborne[:-1]])
    usable = {}
    out = {}
    for i, name in enumerate(AXES):
        angle, rate, command = axis_signals(x, eta_d, i)
        ok = contact_steady if name in ground_axes else airborne
        starts = contiguous_starts(t, dt, WINDOW, ok)[::STRIDE]
        sel = np.zeros(len(t), dtype=bool)
        for s in starts:
            sel[s:s + WINDOW + 1] = True
        if len(starts) < 3:
            out[name] = f"{AXIS_NAMES[name]} ({name}) has too few usable windows ({len(starts)})" + \
                        ("" if name in ground_axes else " in flight")
            continue
        span = np.percentile(command[sel], 95) - np.percentile(command[sel], 5)
        if span < MIN_RANGE:
            out[name] = (f"{AXIS_NAMES[name]} ({name}) is not excited: its command spans "
                         f"{math.degrees(span):.2f} deg (5..95 %), at least "
                         f"{math.degrees(MIN_RANGE):.1f} deg needed")
            continue
        usable[name] = (angle, rate, command, starts, a_max[i])
    if not usable:
        return out, None

    def total(delay):
        score = 0.0
        fits = {}
        for name, (angle, rate, command, starts, amax) in usable.items():
            k, kd, r2 = fit_axis(angle, rate, command, starts, dt, delay, amax)
            fits[name] = (k, kd, r2)
            score += 1.0 - r2
        return score, fits

    scores = {float(d): total(float(d)) for d in DELAYS}
    d0 = min(scores, key=lambda d: scores[d][0])
    for d in np.arange(max(d0 - 0.008, 0.0), d0 + 0.0081, 0.002):
        d = float(round(d, 6))
        if d not in scores:
            scores[d] = total(d)
    delay = min(scores, key=lambda d: scores[d][0])
    for name, (k, kd, r2) in scores[delay][1].items():
        if r2 < MIN_R2:
            out[name] = (f"{AXIS_NAMES[name]} ({name}): the second-order model explains too little "
                         f"(R^2 {r2:.2f} < {MIN_R2})")
        elif math.sqrt(k) < MIN_OMEGA:
            out[name] = (f"{AXIS_NAMES[name]} ({name}): the fit finds no restoring gain "
                         f"(k_eta {k:.3g}: the angle drifts rather than follows its command)")
        else:
            out[name] = (k, kd, r2)
    if not any(isinstance(v, tuple) for v in out.values()):
        return out, None   # a delay is only as good as an accepted fit
    return out, delay


# ----------------------------------------------------------------------------- thrust
def identify_thrust(t, x, f, dt, m, g, airborne):
    """(scale, r2, delay, seconds of flight) or a reason string."""
    airborne = airborne & np.isfinite(f)
    starts = contiguous_starts(t, dt, THRUST_WINDOW + 3, airborne)
    if len(starts) < MIN_FLIGHT_WINDOWS:
        return (f"thrust_scale needs at least {MIN_FLIGHT_WINDOWS} windows of "
                f"{THRUST_WINDOW * dt:.2f} s in flight (found {len(starts)})")
    tilt = np.cos(x[:, 4]) * np.cos(x[:, 5])
    vz = x[:, 8]
    best = None
    for delay in DELAYS:
        j, r = int(delay // dt), (delay - dt * int(delay // dt)) / dt
        a, b = [], []
        for s in starts:
            s0 = s + 3  # room for the delay's older commands
            n = np.arange(s0, s0 + THRUST_WINDOW)
            cmd = (r * f[np.maximum(n - j - 1, 0)] + (1.0 - r) * f[np.maximum(n - j, 0)])
            a.append(np.sum(cmd * tilt[n]) * dt / m)
            b.append(vz[s0 + THRUST_WINDOW] - vz[s0] + g * THRUST_WINDOW * dt)
        a, b = np.array(a), np.array(b)
        scale = float(a @ b / (a @ a))
        dv = b - g * THRUST_WINDOW * dt
        sse = float(np.sum((b - scale * a) ** 2))
        r2 = 1.0 - sse / float(np.sum(dv ** 2)) if np.sum(dv ** 2) > 0 else -math.inf
        if best is None or sse < best[0]:
            best = (sse, scale, r2, float(delay))
    _, scale, r2, delay = best
    if r2 < MIN_R2:
        return f"thrust_scale: the fit explains too little of the vertical motion (R^2 {r2:.2f} < {MIN_R2})"
    return scale, r2, delay, float(np.sum(airborne) * dt)


# ----------------------------------------------------------------------------- resistance
MIN_SPEED = 0.05   # m/s: a ground window counts (Coulomb friction acts) while moving this fast


def _unexplained(x, f, dt, m, s0, n, scale, j):
    """Per window: (thrust, the velocity's change) with the thrust as the vehicle made it."""
    cmd = scale * f[np.maximum(n - j, 0)]
    return cmd, x[s0 + THRUST_WINDOW, 6:9] - x[s0, 6:9]


def _finite_windows(rows, b):
    """(A, b) of the windows whose every number is finite (an autopilot's log may lack the
    thrust command: NaN), as arrays."""
    if not len(rows):
        return np.zeros((0, 1)), np.zeros(0)
    A, b = np.array(rows, dtype=float), np.array(b, dtype=float)
    ok = np.all(np.isfinite(A), axis=1) & np.isfinite(b)
    return A[ok], b[ok]


def _lstsq(A, b):
    """Least squares with non-negative coefficients (a negative one is dropped and refitted)."""
    coef = np.linalg.lstsq(A, b, rcond=None)[0]
    for i in range(A.shape[1]):
        if coef[i] < 0.0:
            keep = [k for k in range(A.shape[1]) if k != i]
            sub = np.linalg.lstsq(A[:, keep], b, rcond=None)[0]
            coef = np.zeros(A.shape[1])
            coef[keep] = np.maximum(sub, 0.0)
            break
    sse = float(np.sum((b - A @ coef) ** 2))
    tot = float(np.sum(b ** 2))
    return coef, (1.0 - sse / tot if tot > 0 else -math.inf)


def identify_ground(t, x, f, dt, m, g, scale, delay, axle):
    """(rolling_resistance, wheel_drag, r2, windows) or a reason string. axle: the wheels'
    spacing (m); each wheel's rolling resistance acts against its own rolling (v +- axle / 2
    psi_dot), so a wheel that rolls backwards in a tight turn pushes the vehicle on."""
    j = int(round(delay / dt))
    c, s_ = np.cos(x[:, 3]), np.sin(x[:, 3])
    v = c * x[:, 6] + s_ * x[:, 7]
    wheels = 0.5 * (np.sign(v + 0.5 * axle * x[:, 9]) + np.sign(v - 0.5 * axle * x[:, 9]))
    ok = (x[:, 2] <= AIRBORNE_Z) & (np.abs(v) > MIN_SPEED)
    rows, b = [], []
    for s0 in contiguous_starts(t, dt, THRUST_WINDOW + 1, ok):
        n = np.arange(s0, s0 + THRUST_WINDOW)
        if len(set(np.sign(v[n]))) != 1:
            continue
        thrust, _ = _unexplained(x, f, dt, m, s0, n, scale, j)
        th, ph = x[n, 4], x[n, 5]
        drive = thrust * np.cos(ph) * np.sin(th)
        normal = np.maximum(m * g - thrust * np.cos(th) * np.cos(ph), 0.0)
        b.append(m * (v[s0 + THRUST_WINDOW] - v[s0]) - np.sum(drive) * dt)
        rows.append([-np.sum(normal * wheels[n]) * dt, -np.sum(v[n]) * dt])
    rows, b = _finite_windows(rows, b)
    if len(rows) < MIN_FLIGHT_WINDOWS:
        return (f"ground resistance needs at least {MIN_FLIGHT_WINDOWS} windows of "
                f"{THRUST_WINDOW * dt:.2f} s driving faster than {MIN_SPEED} m/s (found {len(rows)})")
    coef, r2 = _lstsq(rows, b)
    if r2 < MIN_R2:
        return f"the fit explains too little of the motion on the ground (R^2 {r2:.2f} < {MIN_R2})"
    return float(coef[0]), float(coef[1]), r2, len(rows)


# Windows overlap (a start every cycle): a 0.4 s hop gives 9 windows of 0.2 s that share their
# samples, and a fit of three unknowns through them reads noise as drag. The drag is told from a
# steady force (a wind) only by how the unexplained force changes with the speed, so the fit
# needs windows that share no sample and a speed that changes: 2 s of flight, and the velocity
# along one axis spanning 1 m/s (over which a CdA of 0.05 m^2 changes its drag by 0.03 N, the
# horizontal force of a 0.2 deg tilt error at the paper vehicle's 9.2 N hover thrust).
MIN_DRAG_WINDOWS = 10     # separate flight windows of THRUST_WINDOW cycles
MIN_DRAG_SPAN = 1.0       # m/s: span (5..95 %) of the velocity along x or y in those windows


def separate_starts(starts, length):
    """The starts (ascending) of windows [s, s + length] that share no sample interval."""
    out, free = [], -1
    for s in starts:
        if s >= free:
            out.append(int(s))
            free = s + length
    return out


def identify_air_drag(t, x, f, dt, m, scale, delay, rho):
    """(drag_area, r2, separate windows) or a reason string: the body's quadratic drag in flight."""
    j = int(round(delay / dt))
    starts = contiguous_starts(t, dt, THRUST_WINDOW + 1, x[:, 2] > AIRBORNE_Z)
    found = len(separate_starts(starts, THRUST_WINDOW))
    if found < MIN_DRAG_WINDOWS:
        return (f"air drag needs at least {MIN_DRAG_WINDOWS} separate windows of "
                f"{THRUST_WINDOW * dt:.2f} s in flight (found {found})")
    rows, b, used = [], [], []
    for s0 in starts:
        n = np.arange(s0, s0 + THRUST_WINDOW)
        thrust, dv = _unexplained(x, f, dt, m, s0, n, scale, j)
        ps, th, ph = x[n, 3], x[n, 4], x[n, 5]
        fx = thrust * (np.cos(ph) * np.sin(th) * np.cos(ps) + np.sin(ph) * np.sin(ps))
        fy = thrust * (np.cos(ph) * np.sin(th) * np.sin(ps) - np.sin(ph) * np.cos(ps))
        speed = np.hypot(x[n, 6], x[n, 7])
        pair = [[-np.sum(speed * x[n, 6 + k]) * dt, THRUST_WINDOW * dt * (k == 0),
                 THRUST_WINDOW * dt * (k == 1)] for k in (0, 1)]
        pb = [m * dv[k] - np.sum(fk) * dt for k, fk in ((0, fx), (1, fy))]
        if np.all(np.isfinite(pair)) and np.all(np.isfinite(pb)):   # a log may lack the thrust (NaN)
            rows += pair
            b += pb
            used.append(s0)
    found = len(separate_starts(used, THRUST_WINDOW))
    if found < MIN_DRAG_WINDOWS:
        return (f"air drag needs at least {MIN_DRAG_WINDOWS} separate windows of "
                f"{THRUST_WINDOW * dt:.2f} s in flight with a thrust command (found {found})")
    samples = np.unique(np.concatenate([np.arange(s, s + THRUST_WINDOW + 1) for s in used]))
    span = max(float(np.diff(np.percentile(x[samples, k], [5, 95]))[0]) for k in (6, 7))
    if span < MIN_DRAG_SPAN:
        return (f"air drag needs the velocity in flight to span at least {MIN_DRAG_SPAN:g} m/s "
                f"along x or y (found {span:.2f} m/s): a steady wind takes up the drag of a "
                f"speed that hardly changes")
    A, b = np.array(rows, dtype=float), np.array(b, dtype=float)
    coef = np.linalg.lstsq(A, b, rcond=None)[0]
    if coef[0] < 0.0:
        coef = np.array([0.0, *np.linalg.lstsq(A[:, 1:], b, rcond=None)[0]])
    tot = float(np.sum(b ** 2))
    r2 = 1.0 - float(np.sum((b - A @ coef) ** 2)) / tot if tot > 0 else -math.inf
    if r2 < MIN_R2:
        return f"the fit explains too little of the horizontal motion in flight (R^2 {r2:.2f} < {MIN_R2})"
    return float(2.0 * coef[0] / rho), r2, found
