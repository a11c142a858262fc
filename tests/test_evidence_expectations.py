"""The expectation rule and the failure classes (evidence/expectations.py), and a sweep row that
carries them."""
import pytest

from twdrone_mav.evidence.expectations import DRIVE_MAX_FLIGHT_S, expect_met, failure
from twdrone_mav.tools.sweep import markdown, verdict

OK = {"reached_goal": True, "collided": False, "collisions": 0, "flight_time_s": 0.0,
      "final_distance_m": 0.03, "final_speed_m_s": 0.01}


def row(**kw):
    return {**OK, **kw}


def test_drive_means_reached_without_collision_and_at_most_a_second_of_flight():
    assert expect_met("drive", row()) == (True, None)
    assert expect_met("drive", row(flight_time_s=DRIVE_MAX_FLIGHT_S)) == (True, None)
    assert expect_met("drive", row(flight_time_s=2.34)) == (
        False, "flew 2.3 s, expected drive only (<= 1 s)")
    assert expect_met("drive", row(reached_goal=False, final_distance_m=1.43)) == (
        False, "did not reach the goal (1.43 m short)")
    assert expect_met("drive", row(collided=True, collisions=3)) == (False, "collided (3 collisions)")


def test_fly_means_reached_without_collision_and_some_flight():
    assert expect_met("fly", row(flight_time_s=2.3)) == (True, None)
    assert expect_met("fly", row()) == (False, "never left the ground, expected to fly")
    assert expect_met("fly", row(flight_time_s=2.3, collided=True, collisions=1))[0] is False
    assert expect_met("fly", {"error": "GuideRefused: x", "reached_goal": False}) == (
        False, "the run failed: GuideRefused: x")


def test_no_expectation_is_null_and_an_unknown_one_is_an_error():
    assert expect_met("", row(flight_time_s=5.0)) == (None, None)
    with pytest.raises(ValueError, match="hover"):
        expect_met("hover", row())


@pytest.mark.parametrize("r, cls", [
    (row(), None),
    (row(flight_time_s=3.0), None),   # a failure is about the run; the expectation is judged apart
    (row(collided=True, collisions=2), "collided"),
    (row(reached_goal=False, final_distance_m=1.5, final_speed_m_s=0.001), "stuck"),
    (row(reached_goal=False, final_distance_m=0.5, final_speed_m_s=0.3), "timed out"),
    (row(reached_goal=False, final_distance_m=0.05, final_speed_m_s=0.2), "timed out"),
    ({"reached_goal": False, "collided": False, "final_distance_m": 1.0}, "not reached"),
    ({"error": "GuideRefused: the scenario's goal is refused: goal inside obstacle 2",
      "refused": True, "reached_goal": False}, "refused"),
    ({"error": "GuideRefused: the scenario's goal is refused: no path within 15 m",
      "refused": True, "reached_goal": False}, "no path found"),
    ({"error": "GuideRefused: the scenario's goal is refused: goal enclosed", "reached_goal": False},
     "no path found"),
    ({"error": "twdrone sim ran past 600 s and was stopped", "reached_goal": False}, "error"),
])
def test_every_failure_has_its_class(r, cls):
    assert failure(r) == cls


def test_a_row_carries_its_verdict_and_the_table_counts_it():
    rows = []
    for seed, figures in enumerate([row(), row(flight_time_s=2.34),
                                    row(reached_goal=False, final_distance_m=1.5,
                                        final_speed_m_s=0.0)]):
        full = {**figures, "ess": {"p50": 75.0}, "roughness": {"rms_dtheta_rad": 0.02, "rms_df_N": 0.3},
                "saturated_fraction": 0.0, "energy_vs_hover": 0.1, "plan_ms": {"p50": 3.0},
                "cycles": 500}
        rows.append({"scenario": "posts", "variant": "defaults", "seed": seed, **full,
                     **verdict("drive", full)})
    assert [(r["expect"], r["expect_met"], r["failure"]) for r in rows] == [
        ("drive", True, None), ("drive", False, None), ("drive", False, "stuck")]
    assert rows[1]["expect_why"] == "flew 2.3 s, expected drive only (<= 1 s)"
    text = markdown(rows)
    assert "| posts | defaults | 2/3 | 0/3 |" in text and "| 1/3 | stuck 1 |" in text
    assert "All 3 runs: 2/3 succeeded (67 %); expectations met 1/3; failures: stuck 1." in text
    assert verdict("", full) == {"expect": "", "expect_met": None, "expect_why": None,
                                 "failure": "stuck"}
