"""The auxiliary controller of Sec. V-A-4: PD + gravity compensation, rolled out with F.

mu = -K_xi (xi - xi_d) - K_xi_dot (xi_dot - xi_dot_d), n = |mu + g e_z|, f = m n.
- Flight (u = [f, 0, theta_d, phi_d]): theta_d = atan(mu_x / (mu_z + g)), phi_d = asin(-mu_y / n),
  yaw 0, exactly as the paper writes it.
- Ground (u = [f, psi_d, theta_d, 0]): roll is 0, so the lateral demand cannot tilt the thrust; it
  steers the heading instead (docs/design.md 3: the paper's literal asin(-mu_y / n) as a yaw steers
  away from the reference). psi_d points the axle's normal along the horizontal demand
  [mu_x, mu_y], driving backward rather than turning round when the demand lies behind, and holds
  the yaw once the demand is below STEER_DEADBAND (its direction is then noise). The pitch acts
  along the heading, theta_d = atan(mu_fwd / (mu_z + g)); the thrust is the paper's gravity
  compensation f = m n. Its lateral part, which roll 0 cannot realise, lifts f cos(theta) a little
  above m g while the heading turns: the prior's samples sit just above lift-off, which is what
  lets them leave the ground (measured: 10/10 paper-scenario seeds with it, 8/10 with a thrust
  that balances gravity exactly; docs/design.md).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..model.dynamics import predict_step, wrap_angle
from .packing import REF_XI, REF_XI_DOT

GROUND_SPACE = 0
FLIGHT_SPACE = 1
STEER_DEADBAND = 0.02  # m/s^2 of horizontal demand below which the ground law holds its yaw


@njit(cache=True)
def aux_input(x, ref, k_xi, k_xi_dot, space, m, g, u, turn_round=False):
    """The auxiliary controller's input for state x (12,) and a reference row (packing.REF_*)
    -> u (4,). turn_round: on the ground, turn toward a demand behind rather than reverse (a
    forward camera then looks where the vehicle goes: Planner.set_forward)."""
    mx = -k_xi[0] * (x[0] - ref[REF_XI]) - k_xi_dot[0] * (x[6] - ref[REF_XI_DOT])
    my = -k_xi[1] * (x[1] - ref[REF_XI + 1]) - k_xi_dot[1] * (x[7] - ref[REF_XI_DOT + 1])
    mz = -k_xi[2] * (x[2] - ref[REF_XI + 2]) - k_xi_dot[2] * (x[8] - ref[REF_XI_DOT + 2])
    n = math.sqrt(mx * mx + my * my + (mz + g) ** 2)
    u[0] = m * n
    if space == FLIGHT_SPACE:
        u[1] = 0.0
        u[2] = math.atan(mx / (mz + g))
        u[3] = math.asin(max(-1.0, min(1.0, -my / n)))
    else:
        psi = x[3]
        turn = 0.0
        if math.hypot(mx, my) > STEER_DEADBAND:
            turn = wrap_angle(math.atan2(my, mx) - psi)
            if not turn_round:   # demand behind: reverse instead of turning round
                if turn > 0.5 * math.pi:
                    turn -= math.pi
                elif turn < -0.5 * math.pi:
                    turn += math.pi
        fwd = math.cos(psi) * mx + math.sin(psi) * my
        u[1] = psi + turn
        u[2] = math.atan(fwd / (mz + g))
        u[3] = 0.0


@njit(cache=True, nogil=True)
def aux_rollout(x0, ref, k_xi, k_xi_dot, space, att, m, g, e, dt, rest_speed, lo, hi, out_u,
                dist=None, turn_round=False):
    """Roll the auxiliary controller out over the horizon with the prediction model F.

    ref: (T+1, N_REF) the reference (packing.pack_reference); att: the attitude part of F
    (model.dynamics.predict); lo/hi: (4,) input limits (yaw limits relative to x0's yaw);
    out_u: (T, 4) the auxiliary input sequence u_aux, clipped to the limits. dist: the external
    acceleration the model adds (packing.pack_disturbance), None for none. turn_round: aux_input's.
    """
    T = out_u.shape[0]
    x = x0.copy()
    xn = np.empty(12)
    u = np.empty(4)
    for j in range(T):
        aux_input(x, ref[j], k_xi, k_xi_dot, space, m, g, u, turn_round)
        for i in range(4):
            u[i] = min(max(u[i], lo[i]), hi[i])
        out_u[j, :] = u
        predict_step(x, u, att, m, g, e, dt, rest_speed, xn, dist)
        x[:] = xn
