"""The per-cycle record: what the control loop hands the logger once per control cycle.

A record is a plain dict of JSON types (lists, floats, ints, str, bool, None), so the writer can
serialise it off the control thread without knowing the loop. All vectors are in the paper's
world frame (NWU, z up; angles eta = [psi, theta, phi]). Keys:

    cycle        int     control cycle index, 0, 1, 2, ... (one record per cycle, none skipped)
    t_sim        float   vehicle time of the state (s; sim time in lockstep)
    t_wall       float   time.time() when the cycle started
    state        {xi: [3], eta: [3], xi_dot: [3], eta_dot: [3]}   the state the planner saw
    measured     the telemetry's state, when real-time latency compensation predicted `state`
                 from it (else None); latency_s: float, the delay it compensated (0 in lockstep)
    reference    {xi_d: [3], xi_dot_d: [3]}                      at t_plan
    t_plan       float   the reference time the planner used (s since the run's start)
    mode         str     "O-Ground" | "N-Ground" | "Flight" (eq. 4)
    input_space  str     "ground" | "flight" (eq. 11)
    command      {f: N, eta_d: [3], tau: [3] | None, thrust_norm: 0..1}
    planner      {min_cost, mean_cost, ess, collide_frac, plan_ms, overrun: bool,
                  late: int | None  (overrun: the command sent was the previous plan's u_seq[late]),
                  cost_terms: {tracking, velocity, input, control, collision, terminal}}  (best sample)
    plan         {positions: [[x, y, z], ...]}  the optimal trajectory over the horizon
    replay       {seed: int, step: int, u_prev_crc: int}  what a replay needs to re-run the step
    safety       str | None   a safe action in force this cycle ("stale telemetry", "nan state", ...)
    goals        [ {goal: [3], source: [sysid, compid], t_wall, accepted: bool, reason: str | None} ]
                 | None   goals received at run time and decided on this cycle (goals.py)
    reference_change  {start: [3], goal: [3], t0} | None   the planner flies, from this cycle on,
                 goals.reference_to(goal, start, t0) (an accepted goal, once its reference is built)
"""
from __future__ import annotations

import numpy as np

CYCLE_TOPIC = "/twdrone/cycle"


def vec(a) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


def state_dict(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"xi": vec(x[0:3]), "eta": vec(x[3:6]), "xi_dot": vec(x[6:9]), "eta_dot": vec(x[9:12])}


def state_from_dict(d) -> np.ndarray:
    return np.array(d["xi"] + d["eta"] + d["xi_dot"] + d["eta_dot"], dtype=float)
