"""A run's verdict from its row: whether the scenario's `[expect]` was met, and what kind of
failure a failed run is. Pure functions of a sweep row (tools/sweep.py), so old rows can be
judged again and the rule is written once (docs/design.md 4, "Expectations").

The rule ([expect] behaviour):
- "drive": reached the goal, no collision, at most DRIVE_MAX_FLIGHT_S of flight (the ground
  path is open: a hop over a bump is tolerated, a flight is not);
- "fly": reached the goal, no collision, some flight (flight time > 0: something had to be
  flown over, or the goal is in the air);
- "" (no expectation): null, with no reason.

Failure classes (None for a success): "refused" (the goal inside an obstacle), "no path found"
(the guide proved the course blocked), "error" (the run itself failed), "collided", "stuck"
(ended short of the goal at rest), "timed out" (still moving when the run ended; at rest means
below the goal's GOAL_SPEED_M_S) and "not reached" (a row without its final speed, older than
this rule: stuck or timed out, which is not known).
"""
from __future__ import annotations

from ..planner.reference import GOAL_SPEED_M_S

DRIVE_MAX_FLIGHT_S = 1.0
FAILURES = ("refused", "no path found", "error", "collided", "stuck", "timed out", "not reached")


def succeeded(row: dict) -> bool:
    return bool(row.get("reached_goal")) and not row.get("collided") and "error" not in row


def expect_met(behaviour: str, row: dict) -> tuple[bool | None, str | None]:
    """(met, why not) of a row against the scenario's expect.behaviour."""
    if not behaviour:
        return None, None
    if behaviour not in ("drive", "fly"):
        raise ValueError(f"expect.behaviour must be \"drive\", \"fly\" or \"\" (got {behaviour!r})")
    if "error" in row:
        return False, f"the run failed: {row['error']}"
    if row.get("collided"):
        return False, f"collided ({row.get('collisions')} collisions)"
    if not row.get("reached_goal"):
        dist = row.get("final_distance_m")
        return False, "did not reach the goal" + (f" ({dist:.2f} m short)" if dist is not None else "")
    flight = float(row.get("flight_time_s") or 0.0)
    if behaviour == "drive" and flight > DRIVE_MAX_FLIGHT_S:
        return False, f"flew {flight:.1f} s, expected drive only (<= {DRIVE_MAX_FLIGHT_S:g} s)"
    if behaviour == "fly" and not flight > 0.0:
        return False, "never left the ground, expected to fly"
    return True, None


def failure(row: dict) -> str | None:
    """The failure class of a row (FAILURES), None when the run succeeded."""
    if succeeded(row):
        return None
    if "error" in row:
        why = str(row["error"])
        if row.get("refused") or why.startswith("GuideRefused"):
            return "refused" if "inside obstacle" in why else "no path found"
        return "error"
    if row.get("collided"):
        return "collided"
    speed = row.get("final_speed_m_s")
    if speed is None:
        return "not reached"
    return "stuck" if speed < GOAL_SPEED_M_S else "timed out"
