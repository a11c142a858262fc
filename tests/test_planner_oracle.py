"""The planner's kernels on a small problem against the NumPy oracle (planner/oracle.py), and the
obstacle clearance against geometry by hand.

Small enough to run with numba's JIT disabled (NUMBA_DISABLE_JIT=1), which `.ci/run` does so that
coverage sees the kernels' lines; with the JIT on they check the compiled kernels the same way.
"""
import dataclasses
import math

import numpy as np
import pytest

from twdrone_mav.planner.kernels import TERM_NAMES
from twdrone_mav.planner.planner import Planner
from twdrone_mav.planner.oracle import reference_step
from twdrone_mav.model.obstacles import clearance, in_collision, pack_obstacles
from twdrone_mav.settings import Obstacle

SMALL = dict(K=40, k_aux=8, horizon=20, noise_pool=1 << 12, w_du=(0.5, 1.0, 2.0, 3.0))


def _x(**kw):
    idx = {"x": 0, "y": 1, "z": 2, "psi": 3, "theta": 4, "phi": 5, "vx": 6, "vy": 7, "vz": 8}
    x = np.zeros(12)
    for k, v in kw.items():
        x[idx[k]] = v
    return x


STATES = [
    (_x(), 0.0),                                                    # at rest at the start
    (_x(x=0.9, y=0.1, psi=0.2, theta=0.05, vx=0.45, vy=0.08), 2.5),  # driving
    (_x(x=1.2, y=0.15, z=0.1, psi=0.1, vx=0.4, vz=-0.3, phi=0.05), 3.0),  # N-Ground, coming down
    (_x(x=1.75, y=0.2, z=0.3, theta=0.1, phi=-0.05, vx=0.5, vz=0.1), 4.0),  # flight, at the cylinder
]


@pytest.mark.parametrize("model, temperature", [("second_order", "ess"), ("instant", "fixed"),
                                                ("second_order", "spread")])
def test_small_planner_matches_the_numpy_oracle(cfg, model, temperature):
    p = Planner(cfg.replace(planner=dataclasses.replace(cfg.planner, attitude_model=model,
                                                        temperature=temperature, **SMALL)), seed=3)
    seen = plan_against_the_oracle(p, STATES)
    # every cost term, collision included, was non-zero somewhere: each one was compared
    assert dict(zip(TERM_NAMES, seen)) == {name: True for name in TERM_NAMES}


BOXES_AND_SPHERES = (
    # a turned box just ahead of the flight state, a sphere just ahead of the driving state:
    # the samples cross the inflated surfaces, where an inside test that is a little off shows
    Obstacle(type="box", center=(2.2, 0.2, 0.3), size=(0.3, 0.6, 0.4), yaw=0.3, pitch=0.2, roll=-0.1),
    Obstacle(type="sphere", center=(1.35, 0.15, 0.05), radius=0.1),
)


@pytest.mark.parametrize("precision, tol", [("float64", {}),
                                            ("float32", dict(cost_rtol=1e-5, lam_rtol=1e-3,
                                                             u_atol=1e-4))])
def test_boxes_and_spheres_in_the_kernel_match_the_oracle(cfg, precision, tol):
    """The kernel's box and sphere branches (their lane loops) against the NumPy oracle's
    distances, the collision term non-zero on both."""
    scenario = dataclasses.replace(cfg.scenario, obstacles=BOXES_AND_SPHERES)
    p = Planner(cfg.replace(scenario=scenario, planner=dataclasses.replace(
        cfg.planner, precision=precision, **SMALL)), seed=3)
    hits = []
    for n, (x, t) in enumerate(STATES):
        plan_against_the_oracle(p, [(x, t)], **tol)
        hits.append(bool(np.any(p.terms[:, TERM_NAMES.index("collision")] > 0)))
    assert hits[1] and hits[3]   # the sphere on the drive, the box in flight


def test_a_cylinder_after_the_shapes_is_still_tested(cfg):
    """The planner puts the cylinders first; given them last, the kernel's fallback tests them
    by kind too (the paper's lying bar, met by the flight state), as the oracle does."""
    scenario = dataclasses.replace(cfg.scenario, obstacles=BOXES_AND_SPHERES + cfg.scenario.obstacles[:1])
    p = Planner(cfg.replace(scenario=scenario, planner=dataclasses.replace(cfg.planner, **SMALL)),
                seed=3)
    assert p.obstacles[0, 9] == 0.0                      # sorted: the cylinder first
    p.obstacles = np.ascontiguousarray(p.obstacles[::-1])   # now last
    seen = plan_against_the_oracle(p, STATES)
    assert seen[TERM_NAMES.index("collision")]


def test_float32_lanes_agree_with_the_float64_oracle(cfg):
    """planner.precision = "float32": the rollouts in float32 (eps 6e-8) over a 20-step horizon;
    the costs within 1e-5 relative of the float64 oracle (seen: 3e-7), lambda within the
    search's own resolution (seen: 6e-5), u* within 1e-4 (N, rad; seen: 3e-6)."""
    p = Planner(cfg.replace(planner=dataclasses.replace(cfg.planner, precision="float32", **SMALL)),
                seed=3)
    assert p.ft is np.float32
    seen = plan_against_the_oracle(p, STATES, cost_rtol=1e-5, lam_rtol=1e-3, u_atol=1e-4)
    assert dict(zip(TERM_NAMES, seen)) == {name: True for name in TERM_NAMES}


def plan_against_the_oracle(p, states, cost_rtol=1e-9, lam_rtol=1e-6, u_atol=1e-8):
    """Plan each (x, t) of states with p and with the NumPy oracle (step n for the n-th); the
    costs, terms, lambda and u* must agree (the tolerances: float64 lanes' unless given).
    Returns which cost terms were non-zero somewhere."""
    seen = np.zeros(len(TERM_NAMES), dtype=bool)
    for n, (x, t) in enumerate(states):
        u_ref, costs_ref, terms_ref, lam_ref = reference_step(p, x, t, n)
        res = p.plan(x, t, n)
        np.testing.assert_allclose(p.costs, costs_ref, rtol=cost_rtol)
        np.testing.assert_allclose(p.terms, terms_ref, rtol=cost_rtol, atol=1e-6)
        assert res.stats["lambda"] == pytest.approx(lam_ref, rel=lam_rtol)
        np.testing.assert_allclose(res.u_seq, u_ref, rtol=0, atol=u_atol)
        assert res.trajectory.shape == (p.T + 1, 3) and np.all(np.isfinite(res.trajectory))
        assert 1.0 - 1e-9 <= res.stats["ess"] <= p.K and 0.0 <= res.stats["aux_weight"] <= 1.0 + 1e-12
        seen |= np.any(p.terms > 0, axis=0)
    return seen


def test_clearance_of_a_lying_cylinder_by_hand():
    # the paper's lying cylinder: axis y, centre (2, 0, 0.14), radius 0.05, infinite
    ob = Obstacle(center=(2.0, 0.0, 0.14), axis=(0.0, 1.0, 0.0), radius=0.05)
    packed = pack_obstacles([ob], 0.28, 0.35)
    pad = 0.5 * math.hypot(0.28, 0.35)
    for p, dist in (((2.0, 5.0, 1.0), 0.86), ((2.5, -3.0, 0.14), 0.5), ((1.7, 0.0, 0.54), 0.5)):
        assert clearance(*p, packed[0]) == pytest.approx(dist - 0.05 - pad, abs=1e-12)
    assert in_collision(2.0, 0.0, 0.3, packed) and not in_collision(2.0, 0.0, 1.0, packed)


def test_clearance_of_a_finite_post_by_hand():
    # an upright post of length 1 at the origin: beyond its end the distance is to its rim
    ob = Obstacle(center=(0.0, 0.0, 0.5), axis=(0.0, 0.0, 2.0), radius=0.1, length=1.0)
    packed = pack_obstacles([ob], 0.28, 0.35, margin=0.0)
    pad = 0.5 * math.hypot(0.28, 0.35)
    assert clearance(0.6, 0.0, 0.5, packed[0]) == pytest.approx(0.5 - pad, abs=1e-12)
    above = clearance(0.0, 0.0, 1.5, packed[0])      # straight above the end cap
    assert above == pytest.approx(0.5 - pad, abs=1e-12)
    corner = clearance(0.4, 0.0, 1.4, packed[0])     # beyond rim and cap: distance to the rim circle
    assert corner == pytest.approx(math.hypot(0.3, 0.4) - pad, abs=1e-12)


class _Above:
    """A reference resting 0.2 m above (1, 0): a goal in the air over a drone on the ground."""

    def sample(self, t):
        out = np.zeros((len(t), 6))
        out[:, 0], out[:, 2] = 1.0, 0.2
        return out


@pytest.mark.parametrize("seed", [0, 1])
def test_the_contact_guard_and_the_flight_noise_match_the_oracle(cfg, seed):
    """At rest on the ground below a goal in the air: the samples carry the flight noise (the
    reference flies), and the kernel's plan, cooled where its contact differs from the best
    sample's (Planner._keep_contact; seed 0: down to the best sample itself, seed 1: one
    cooling), is the oracle's, which cools by its own loop."""
    p = Planner(cfg.replace(planner=dataclasses.replace(cfg.planner, **SMALL)), seed=seed)
    p.set_reference(_Above())
    x, cooled = _x(x=1.0), []
    for n in range(6):
        u_ref, costs_ref, _, lam_ref = reference_step(p, x, 0.02 * n, n)
        res = p.plan(x, 0.02 * n, n)
        assert p.noise is p.noise_flight
        np.testing.assert_allclose(p.costs, costs_ref, rtol=1e-9)
        assert res.stats["lambda"] == pytest.approx(lam_ref, rel=1e-6)
        np.testing.assert_allclose(res.u_seq, u_ref, rtol=0, atol=1e-8)
        cooled.append(res.stats["contact_cooled"])
    assert max(cooled) == (5 if seed == 0 else 1), cooled   # the guard was exercised
