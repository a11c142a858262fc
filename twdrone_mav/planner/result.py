"""What one planning step returns (Planner.plan)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PlanResult:
    """One planning step's output (all in the paper frame)."""
    u: np.ndarray            # (4,) [f, psi_d, theta_d, phi_d] to apply now
    mode: int                # eq. (4)
    space: int               # GROUND_SPACE or FLIGHT_SPACE (eq. 11)
    u_seq: np.ndarray        # (T, 4) the optimal sequence u*
    trajectory: np.ndarray   # (T+1, 3) predicted positions of u*
    stats: dict

    @property
    def f(self) -> float:
        return float(self.u[0])

    @property
    def eta_d(self) -> np.ndarray:
        return self.u[1:4].copy()
