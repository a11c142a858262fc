"""The set-down's spot when the vehicle stops somewhere else (control/set_down.py).

A scripted loop: set_down.fly runs against a vehicle whose states are written out here, a real
spot search over the paper's obstacles and a builder that returns at once, so that what is
tested is the choice of the spot. The case behind it (CI, 2026-12-25): a run ended in flight just
short of the paper's lying bar, moving forwards; the spot chosen was behind the bar, the vehicle
came down beyond it, pressed against the bar on its wheels and stopped, 0.69 m from the spot it
could no longer reach. It must choose again from where it stopped, and say so.
"""
from __future__ import annotations

import concurrent.futures
from types import SimpleNamespace

import numpy as np

from twdrone_mav.control import ending, phases, set_down
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.settings import load_config

DT = 0.02


def _state(x, y, z=0.0):
    s = np.zeros(12)
    s[0:3] = [x, y, z]
    return s


class _Planner:
    def __init__(self, obstacles):
        self.obstacles, self.fence = obstacles, None
        self.reference = SimpleNamespace(sample=lambda ts: np.zeros((len(ts), 3)))


class _Loop:
    """What set_down.fly uses of the control loop; each cycle's state is where(spot, n): the
    vehicle's answer, after n cycles, to being planned to `spot`."""

    def __init__(self, where, start, fail_after=None):
        cfg = load_config(None)
        self.cfg, self.dt, self.lockstep = cfg, DT, False
        self.planner = _Planner(pack_obstacles(cfg.scenario.obstacles, cfg.vehicle.d,
                                               cfg.vehicle.l, 0.0))
        self.where, self.n, self.texts, self.spots = where, 0, [], []
        self.phase = phases.engaged(phases.RunPhase(), heartbeats=3)
        self.link = SimpleNamespace(latest_state=lambda: SimpleNamespace(x=start, t_vehicle=0.0),
                                    send_statustext=lambda t, warning=False: self.texts.append(t),
                                    set_reported_goal=lambda g: self.spots.append(np.array(g)))
        self.goals = SimpleNamespace(end_of_run=lambda why: None, builder=self)
        self.next_reference = None
        self.builds, self.fail_after = 0, fail_after   # builds after fail_after raise

    def submit(self, fn, spot, *args):   # the goal builder: done at once, the spot its reference
        done = concurrent.futures.Future()
        self.builds += 1
        if self.fail_after is not None and self.builds > self.fail_after:
            done.set_exception(RuntimeError("no path"))
        else:
            done.set_result(("reference to", tuple(spot)))
        return done

    def run_cycles(self, res, n_cycles, until=None):
        status = SimpleNamespace(landed_state=1, on_ground=True)
        for _ in range(n_cycles):
            self.n += 1
            spot = self.spots[-1] if self.spots else None
            sample = SimpleNamespace(x=self.where(spot, self.n), t_vehicle=self.n * DT)
            if until is not None and until(sample, status):
                return False
        return False

    def aborted(self):
        return False


def _fly(where, start, fail_after=None):
    loop = _Loop(where, start, fail_after)
    res = SimpleNamespace(stopped_by="duration", set_down=None)
    set_down.fly(loop, res)
    return loop, res.set_down


def test_a_vehicle_stopped_beyond_the_bar_chooses_its_spot_again_from_there():
    # set down over the bar's near side; it comes down beyond it, against it, and stays there
    # whatever it is planned to (the bar is between it and the spot behind)
    stuck = _state(2.24, 0.54)
    loop, sd = _fly(lambda spot, n: stuck if spot is not None and spot[0] < 2.0 else
                    _state(spot[0], spot[1]) if spot is not None else stuck,
                    start=_state(1.67, 0.54, 0.36))
    behind, beyond = loop.spots[0], loop.spots[1]
    assert behind[0] < 2.0 < beyond[0]                      # first behind the bar, then beyond it
    for p in (behind, beyond):
        assert ending.spot_is_clear(p[0:2], loop.planner.obstacles)
    assert np.linalg.norm(beyond[0:2] - stuck[0:2]) < 0.3   # the nearest clear spot from there
    assert sd["settled"] and sd["chosen"] == 2 and sd["distance_m"] < set_down.SPOT_REACHED_M
    np.testing.assert_allclose(sd["first_spot"], behind)
    np.testing.assert_allclose(sd["spot"], beyond)
    assert any("choosing again" in t for t in loop.texts), loop.texts


def test_a_vehicle_that_reaches_its_spot_chooses_once():
    loop, sd = _fly(lambda spot, n: _state(spot[0], spot[1]) if spot is not None else
                    _state(1.67, 0.54, 0.36), start=_state(1.67, 0.54, 0.36))
    assert len(loop.spots) == 1 and sd["chosen"] == 1 and "first_spot" not in sd
    assert sd["settled"] and sd["distance_m"] < 1e-9
    assert not any("choosing again" in t for t in loop.texts)


def test_a_vehicle_stuck_short_of_every_spot_stops_choosing_and_says_how_far_it_is():
    # stuck against the bar whatever the spot: the spot chosen from there is flown to once; the
    # same spot again is not chosen, and the summary gives the distance from it
    stuck = _state(2.24, 0.54)
    loop, sd = _fly(lambda spot, n: stuck, start=_state(1.67, 0.54, 0.36))
    assert len(loop.spots) == 2 == sd["chosen"] and loop.builds == 2
    assert sd["settled"] and sd["distance_m"] > set_down.SPOT_REACHED_M
    assert "first_spot" in sd


def test_a_vehicle_stopped_short_on_clear_ground_rests_there_without_a_second_flight():
    # set down over open ground; it stops 0.13 m short of its spot, where the ground is clear
    first = []

    def where(spot, n):   # short of the first spot, and stays there (at rest nothing moves it)
        if spot is not None and not first:
            first.append(spot)
        return _state(1.0, -0.5) if not first else _state(first[0][0] - 0.13, first[0][1])
    loop, sd = _fly(where, start=_state(1.0, -0.5, 0.4))
    assert loop.builds == 1 and sd["chosen"] == 2 and sd["settled"]
    np.testing.assert_allclose(sd["spot"], [1.0 - 0.13, -0.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(sd["first_spot"], [1.0, -0.5, 0.0], atol=1e-9)
    assert sd["distance_m"] < 1e-9
    assert any("setting down there" in t for t in loop.texts), loop.texts


def test_no_way_to_the_spot_chosen_again_leaves_it_resting_where_it_stopped_and_says_so():
    stuck = _state(2.24, 0.54)
    loop, sd = _fly(lambda spot, n: stuck, start=_state(1.67, 0.54, 0.36), fail_after=1)
    assert loop.builds == 2 and sd["chosen"] == 1 and "first_spot" not in sd
    np.testing.assert_allclose(sd["spot"], loop.spots[0])   # the spot flown to, still
    assert sd["settled"] and sd["distance_m"] > set_down.SPOT_REACHED_M
    assert any("no way to the new spot" in t for t in loop.texts), loop.texts
