"""The planner package after issue 33's split: guide.py and planner.py were cut by job into
modules of at most 400 lines (kernels.py, the numba kernels, excepted), and every name they
defined is still importable from them (many callers import Planner from planner.planner,
make_reference from planner.guide), the same object as in its new home."""
from __future__ import annotations

import importlib
from pathlib import Path

import pytest

import twdrone_mav.planner

PACKAGE = Path(twdrone_mav.planner.__file__).parent
KERNELS = {"kernels.py"}
MAX_LINES = 400

# what each module defined before the split -> the module that defines it now
MOVED = {
    "guide": {
        "guide_search": ["GRID_STEP_M", "HEIGHT_STEP_M", "GRID_MARGIN_M", "GUIDE_RANGE_M", "BLOCKED",
                         "HIGH_FLIGHT_FACTOR", "required_lift", "GuideSearch", "goal_problem",
                         "grid_path"],
        "guide_grid": ["dijkstra", "flood"],
        "guide_path": ["RESAMPLE_M", "SMOOTH_WINDOW_M", "SMOOTH_LIFT_JUMP_M", "resample", "smooth",
                       "smooth_keeping_lift", "ramp"],
        "guide": ["ENDS_SLOPE", "GUIDE_CEILING_M", "GuideReference", "make_reference"],
    },
    "planner": {
        "anytime": ["BLOCK_COST_GAIN"],
        "contact": ["CONTACT_COOLING", "CONTACT_TRIES"],
        "result": ["PlanResult"],
        "transition": ["attitude_transition", "expm2"],
        "warm_start": ["near_yaw", "shift"],
        "planner": ["Planner"],
    },
}


def test_no_planner_module_is_over_400_lines_but_the_kernels():
    long = {p.name: n for p in sorted(PACKAGE.glob("*.py"))
            if p.name not in KERNELS and (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_old_module_still_offers_every_name_it_defined(old):
    before = importlib.import_module(f"twdrone_mav.planner.{old}")
    for home, names in MOVED[old].items():
        now = importlib.import_module(f"twdrone_mav.planner.{home}")
        for name in names:
            assert getattr(before, name) is getattr(now, name), f"{old}.{name}"


def test_the_planner_keeps_its_methods_from_its_parts():
    """Planner's anytime scoring and contact guard live in anytime.py and contact.py (mixins);
    the planner still has them under their names (the budget and the tests use them)."""
    from twdrone_mav.planner.anytime import AnytimeScoring
    from twdrone_mav.planner.contact import ContactGuard
    from twdrone_mav.planner.planner import Planner
    assert issubclass(Planner, AnytimeScoring) and issubclass(Planner, ContactGuard)
    for name in ("_score_until", "_used_samples", "_keep_contact", "_contact", "_finish", "_weigh",
                 "plan", "warmup", "reset_warm_start", "warm_start_crc", "scored_inputs"):
        assert callable(getattr(Planner, name)), name
