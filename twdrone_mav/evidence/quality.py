"""Control-quality figures of a run, as a flight-test engineer reads them (summary.json).

Pure functions over the per-cycle arrays that a run produces (harness, `twdrone sim`, a log):
- `roughness`: RMS of the change between consecutive commands, per input (the yaw change is
  wrapped to (-pi, pi]);
- `saturated_fraction`: cycles with an angle command (theta_d or phi_d) at its limit;
- `energy_vs_hover`: mean over cycles of (f / m g)^1.5, the rotor power relative to hovering by
  momentum theory (P ~ f^1.5), so 1.0 = hovering for the whole run and driving costs about 0;
- `ground_fraction`: cycles whose state has the wheels on the ground;
- `ess_stats`: median and minimum effective sample size of the planning steps.

`StreamingQuality` gives the same figures one planned cycle at a time (control/summary.py's
RunTally), so a long run keeps no per-cycle arrays: its sums run in the cycles' order rather than
numpy's pairwise order (a difference near 1e-15, relatively) and its ESS median is a
streaming.Quantiles' (exact up to EXACT_N cycles, within its ALPHA beyond).
"""
from __future__ import annotations

import math

import numpy as np

from ..model.dynamics import GROUND_TOLERANCE
from .streaming import Quantiles

SATURATION_TOLERANCE = 1e-6  # rad: an angle command this close to its limit counts as at it


def roughness(commands) -> dict:
    """commands (N, 4) [f, psi_d, theta_d, phi_d] -> RMS change per cycle of each input."""
    u = np.asarray(commands, dtype=float).reshape(-1, 4)
    if len(u) < 2:
        return {"rms_df_N": 0.0, "rms_dpsi_rad": 0.0, "rms_dtheta_rad": 0.0, "rms_dphi_rad": 0.0}
    d = np.diff(u, axis=0)
    d[:, 1] = (d[:, 1] + math.pi) % (2.0 * math.pi) - math.pi
    rms = np.sqrt(np.mean(d ** 2, axis=0))
    return {"rms_df_N": float(rms[0]), "rms_dpsi_rad": float(rms[1]),
            "rms_dtheta_rad": float(rms[2]), "rms_dphi_rad": float(rms[3])}


def saturated_fraction(commands, angle_max: float) -> float:
    """Fraction of cycles with |theta_d| or |phi_d| at angle_max."""
    u = np.asarray(commands, dtype=float).reshape(-1, 4)
    if len(u) == 0:
        return 0.0
    at = np.abs(u[:, 2:4]) >= angle_max - SATURATION_TOLERANCE
    return float(np.mean(np.any(at, axis=1)))


def energy_vs_hover(thrust, m: float, g: float) -> float:
    """Mean of (f / m g)^1.5 over the cycles (negative thrust counts as none)."""
    f = np.maximum(np.asarray(thrust, dtype=float), 0.0)
    if len(f) == 0:
        return 0.0
    return float(np.mean((f / (m * g)) ** 1.5))


def ground_fraction(altitudes) -> float:
    """Fraction of cycles whose CoG altitude is on the ground (within GROUND_TOLERANCE)."""
    z = np.asarray(altitudes, dtype=float)
    z = z[np.isfinite(z)]
    if len(z) == 0:
        return 0.0
    return float(np.mean(z <= GROUND_TOLERANCE))


def ess_stats(ess) -> dict:
    e = np.asarray(ess, dtype=float)
    if len(e) == 0:
        return {"p50": None, "min": None}
    return {"p50": float(np.median(e)), "min": float(e.min())}


def control_quality(commands, altitudes, ess, m: float, g: float, angle_max: float) -> dict:
    """The summary's control-quality keys (docs/design.md 4) from a run's planned cycles."""
    u = np.asarray(commands, dtype=float).reshape(-1, 4)
    return {
        "ess": ess_stats(ess),
        "roughness": roughness(u),
        "saturated_fraction": saturated_fraction(u, angle_max),
        "energy_vs_hover": energy_vs_hover(u[:, 0], m, g),
        "ground_fraction": ground_fraction(altitudes),
    }


class StreamingQuality:
    """control_quality's figures over the planned cycles, added one at a time."""

    def __init__(self, m: float, g: float, angle_max: float):
        self.hover, self.limit = m * g, angle_max - SATURATION_TOLERANCE
        self.n = self.saturated = self.z_seen = self.z_ground = 0
        self.energy = 0.0
        self.prev = None                 # the last command [f, psi_d, theta_d, phi_d]
        self.sq = [0.0, 0.0, 0.0, 0.0]   # sums of the squared changes of each input
        self.ess = Quantiles()

    def add(self, command, altitude: float, ess: float) -> None:
        u = [float(c) for c in command]
        if self.prev is not None:
            d = [a - b for a, b in zip(u, self.prev)]
            d[1] = (d[1] + math.pi) % (2.0 * math.pi) - math.pi
            self.sq = [s + c * c for s, c in zip(self.sq, d)]
        self.prev = u
        self.n += 1
        self.saturated += abs(u[2]) >= self.limit or abs(u[3]) >= self.limit
        self.energy += (max(u[0], 0.0) / self.hover) ** 1.5
        if altitude is not None and math.isfinite(altitude):
            self.z_seen += 1
            self.z_ground += altitude <= GROUND_TOLERANCE
        self.ess.add(ess)

    def figures(self) -> dict:
        """control_quality's dict."""
        rms = [math.sqrt(s / (self.n - 1)) if self.n > 1 else 0.0 for s in self.sq]
        e = self.ess
        return {
            "ess": {"p50": e.percentile(50) if e else None, "min": e.min if e else None},
            "roughness": {"rms_df_N": rms[0], "rms_dpsi_rad": rms[1], "rms_dtheta_rad": rms[2],
                          "rms_dphi_rad": rms[3]},
            "saturated_fraction": self.saturated / self.n if self.n else 0.0,
            "energy_vs_hover": self.energy / self.n if self.n else 0.0,
            "ground_fraction": self.z_ground / self.z_seen if self.z_seen else 0.0,
        }
