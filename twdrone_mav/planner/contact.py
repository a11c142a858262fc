"""The planner's contact guard (Planner._keep_contact): where the weighted mean of the samples
would neither take off nor stay (land nor hover), the weights are cooled until the plan makes the
contact decision its best sample makes. A part of Planner (a mixin over its attributes: the
noise, the priors, the weights, the model's parameters, the smoother)."""
from __future__ import annotations

import numpy as np

from ..model.dynamics import GROUND_TOLERANCE
from .kernels import predict_trajectory, sample_inputs, weighted_update
from .warm_start import near_yaw

CONTACT_COOLING = 0.25  # _keep_contact: the temperature's factor per try
CONTACT_TRIES = 4       # ... after which the best sample itself is the update


class ContactGuard:
    """Planner's methods for the plan as flown (_finish) and its contact decision."""

    def _contact(self, x, u_seq, dist):
        """((leaves the ground, touches it) somewhere in the horizon under u_seq, its predicted
        positions (T+1, 3))."""
        traj = predict_trajectory(x, u_seq, self.phys, self.att, dist)
        z = traj[1:, 2]
        return (bool((z > GROUND_TOLERANCE).any()), bool((z <= GROUND_TOLERANCE).any())), traj

    def _finish(self, x, u_seq, lo, hi):
        """The plan as flown: u_seq smoothed after the last commands (planner.smoothing_*)."""
        if self.smoother is None:
            return u_seq
        return np.clip(self.smoother(near_yaw(self.past, x[3]), u_seq), lo, hi)

    def _keep_contact(self, x, costs, used, lam, u_star, dist, lo, hi):
        """(plan, its predicted positions, lam, tries): MPPI's weighted mean of the inputs is a
        plan where the cost is one valley; across a contact decision (take off or stay, land or hover) the mean of both
        kinds is neither: a thrust halfway to hover, which neither climbs nor drives. Measured:
        on the ground below a goal 0.5 m up the takeoff samples were the best (87 000 against
        110 000 for the best resting one) but held little of the weight, and u* (thrust 1.3 N)
        never left the ground. Where the smoothed plan's contact (_contact) differs from the best
        sample's, the weights are cooled (lambda x CONTACT_COOLING) and u* recomputed until they
        agree, the best sample itself after CONTACT_TRIES; elsewhere nothing changes."""
        plan = self._finish(x, u_star, lo, hi)
        best = int(np.argmin(costs))
        seq = np.empty((self.T, 4))
        u_prev, offsets, lo_s, hi_s = self._drawn
        k_best = best if used is None else int(used[best])
        sample_inputs(self.u_aux, u_prev, self.k_aux, self.pool, offsets, self.noise, lo_s, hi_s,
                      k_best, seq, self.ft)
        want, best_traj = self._contact(x, seq, dist)
        got, traj = self._contact(x, plan, dist)
        if got == want:
            return plan, traj, lam, 0
        for tries in range(1, CONTACT_TRIES + 1):
            lam *= CONTACT_COOLING
            self._weigh(costs, used, lam)
            weighted_update(self.weights, self.u_aux, u_prev, self.k_aux, self.pool, offsets,
                            self.noise, lo_s, hi_s, u_star, self.ft)
            plan = self._finish(x, u_star, lo, hi)
            got, traj = self._contact(x, plan, dist)
            if got == want:
                return plan, traj, lam, tries
        self.weights[:] = 0.0
        self.weights[k_best] = 1.0
        return seq, best_traj, lam, CONTACT_TRIES + 1
