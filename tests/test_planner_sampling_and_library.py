"""The planner's sampling and its figures: the temperature search, the coloured noise, the smoothing,
the guide reference, the scenario library and the control-quality figures, each against its definition."""
import math
from pathlib import Path

import numpy as np
import pytest

from twdrone_mav.planner.guide import BLOCKED, GuideReference, ramp, required_lift
from twdrone_mav.planner.kernels import LANES, sample_noise
from twdrone_mav.planner.planner import Planner
from twdrone_mav.model.obstacles import clearance, pack_obstacles
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.evidence.quality import (control_quality, energy_vs_hover, ground_fraction,
                                          roughness, saturated_fraction)
from twdrone_mav.planner.reference import TrapezoidReference
from twdrone_mav.planner.smoothing import SequenceSmoother, savgol_matrix
from twdrone_mav.planner.temperature import (EXP_FLOOR, LOG_RESOLUTION, effective_sample_size,
                                             ess_temperature, exp_nonpositive, softmax_weights,
                                             spread_temperature)

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
K = 1500


def ess_of(costs, lam):
    w = np.empty(len(costs))
    softmax_weights(costs, lam, w)
    return 1.0 / np.sum(w ** 2)


# -- temperature --------------------------------------------------------------------------------

@pytest.mark.parametrize("name, costs", [
    ("one dominant", np.concatenate([[0.0], np.full(K - 1, 1e3)])),
    ("spread", np.random.default_rng(0).uniform(1e5, 3e5, K)),
    ("all colliding", 1e6 * np.random.default_rng(1).integers(1, 4, K)
     + np.random.default_rng(2).uniform(0, 5e3, K)),
])
@pytest.mark.parametrize("fraction", [0.01, 0.05, 0.2])
def test_ess_temperature_hits_its_target(name, costs, fraction):
    target = fraction * K
    lam = ess_temperature(costs, target, 1e-3, 1e9)
    assert ess_of(costs, lam) == pytest.approx(target, rel=0.01), name
    # the weights' own ESS (1 / sum w^2) equals the unnormalised form the search uses
    assert effective_sample_size(costs, costs.min(), lam) == pytest.approx(ess_of(costs, lam),
                                                                           rel=1e-9)


def test_ess_temperature_is_the_root_a_fine_bisection_finds():
    """The Newton search against its definition: the root of ESS(lambda) = target by a plain
    bisection on log lambda to 1e-12, for cost sets whose ESS curve is steep, flat or kinked."""
    rng = np.random.default_rng(5)
    for costs in (rng.uniform(1e5, 3e5, K), rng.gamma(0.3, 1e4, K), 1e6 * rng.integers(0, 3, K)
                  + rng.exponential(2e3, K), np.concatenate([np.zeros(5), np.full(K - 5, 4e4)])
                  + rng.uniform(0, 1.0, K)):
        for target in (0.01 * K, 0.05 * K, 0.3 * K):
            lo, hi = math.log(1.0), math.log(2e4)
            if not ess_of(costs, math.exp(lo)) < target < ess_of(costs, math.exp(hi)):
                continue
            while hi - lo > 1e-12:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if ess_of(costs, math.exp(mid)) < target else (lo, mid)
            assert abs(math.log(ess_temperature(costs, target, 1.0, 2e4)) - lo) < LOG_RESOLUTION


def test_exp_nonpositive_against_libm():
    """The search's SIMD exp: within 2 ulp of math.exp on [-708, 0] (the ends, the points
    where the rounding to n = x / ln 2 turns, random points), exact at 0, 0 below the floor."""
    rng = np.random.default_rng(6)
    turns = -(np.arange(1022) + 0.5) * math.log(2.0)
    x = np.concatenate([[0.0, -0.0, -1e-300, EXP_FLOOR, -1e-8], turns[turns >= EXP_FLOOR],
                        np.nextafter(turns[turns >= EXP_FLOOR], 0.0), rng.uniform(EXP_FLOOR, 0, 20000),
                        -rng.exponential(1.0, 5000)])
    out = np.empty_like(x)
    exp_nonpositive(x, np.empty_like(x), out)
    want = np.array([math.exp(v) for v in x])
    assert np.all(np.abs(out - want) <= 2 * np.spacing(want)), np.max(np.abs(out - want) / np.spacing(want))
    assert out[0] == out[1] == 1.0
    below = np.array([-708.5, -745.0, -1e4, -1e300])
    res = np.ones(4)
    exp_nonpositive(below, np.empty(4), res)
    assert np.all(res == 0.0)


def test_ess_temperature_all_equal_and_out_of_reach():
    equal = np.full(K, 7e4)
    lam = ess_temperature(equal, 0.05 * K, 1.0, 2e4)
    w = np.empty(K)
    softmax_weights(equal, lam, w)
    np.testing.assert_allclose(w, 1.0 / K, rtol=1e-12)   # every lambda gives ESS = K
    # one free sample, the rest colliding (1e6 more): the cap keeps the colliding ones out
    gap = np.concatenate([[1e5], np.full(K - 1, 1.1e6)])
    assert ess_temperature(gap, 0.05 * K, 1.0, 2e4) == 2e4
    assert ess_of(gap, 2e4) == pytest.approx(1.0, abs=1e-9)


def test_ess_grows_with_lambda():
    costs = np.random.default_rng(3).gamma(2.0, 1e4, K)
    lams = np.geomspace(1.0, 1e6, 40)
    ess = [effective_sample_size(costs, costs.min(), lam) for lam in lams]
    assert np.all(np.diff(ess) >= -1e-9) and ess[0] < 2 and ess[-1] > 0.99 * K


def test_spread_temperature():
    costs = np.array([10.0, 20.0, 30.0, 1e6, 50.0])
    assert spread_temperature(costs, 0.1, 1e-3, 1e9) == pytest.approx(0.1 * (30.0 - 10.0))
    assert spread_temperature(costs, 0.1, 5.0, 1e9) == 5.0


# -- coloured noise -----------------------------------------------------------------------------

@pytest.mark.parametrize("a", [0.0, 0.6, 0.95])
def test_noise_autocorrelation_matches_the_ar1_design(a):
    T, n_seq = 100, 4000
    pool = np.random.default_rng(4).standard_normal(4 * T * n_seq).astype(np.float32)
    std = np.array([1.5, 0.2, 0.1, 0.05])
    noise = np.array([*std, a, math.sqrt(1 - a * a)])
    eps = np.empty((n_seq, T, 4))
    out = np.empty((T, 4))
    for k in range(n_seq):
        sample_noise(pool, 4 * T * LANES * (k // LANES) + k % LANES, noise, T, out)  # disjoint
        eps[k] = out
    z = eps / std                                              # unit variance at every step
    np.testing.assert_allclose(z.var(axis=(0, 2)), 1.0, atol=0.08)
    for lag in (1, 2, 5, 10):
        r = np.mean(z[:, :-lag] * z[:, lag:])
        assert r == pytest.approx(a ** lag, abs=0.02), lag


# -- smoothing ----------------------------------------------------------------------------------

@pytest.mark.parametrize("window, order", [(15, 2), (9, 1), (5, 3)])
def test_smoothing_keeps_polynomials_up_to_its_order(window, order):
    T, hist = 100, window // 2
    sm = SequenceSmoother(T, window, order, history=hist)
    t = np.arange(-hist, T, dtype=float)
    for deg in range(order + 1):
        seq = np.column_stack([0.3 * t ** deg, -2.0 + 0 * t, 1e-2 * t ** deg, 5.0 + 0.01 * t])
        out = sm(seq[:hist], seq[hist:])
        np.testing.assert_allclose(out, seq[hist:], rtol=1e-9, atol=1e-9)


def test_smoothing_reduces_noise_and_rejects_bad_windows():
    S = savgol_matrix(100, 15, 2)
    np.testing.assert_allclose(S.sum(axis=1), 1.0, atol=1e-12)   # a constant passes
    x = np.random.default_rng(5).standard_normal(100)
    assert np.std(np.diff(S @ x)) < 0.3 * np.std(np.diff(x))
    for window, order in ((4, 2), (5, 5), (0, 0)):
        with pytest.raises(ValueError):
            savgol_matrix(100, window, order)


# -- control-quality figures --------------------------------------------------------------------

def test_quality_figures_on_hand_computed_commands():
    m, g = 0.938, 9.81
    hover = m * g
    u = np.array([[hover, 3.1, 0.0, 0.0],
                  [hover + 1.0, -3.1, 0.6, 0.0],     # yaw across +-pi: a change of 0.0832 rad
                  [hover - 1.0, -3.1, 0.2, -0.6]])
    r = roughness(u)
    assert r["rms_df_N"] == pytest.approx(math.sqrt((1 + 4) / 2))
    assert r["rms_dpsi_rad"] == pytest.approx(math.sqrt((2 * math.pi - 6.2) ** 2 / 2))
    assert r["rms_dtheta_rad"] == pytest.approx(math.sqrt((0.36 + 0.16) / 2))
    assert r["rms_dphi_rad"] == pytest.approx(math.sqrt(0.36 / 2))
    assert saturated_fraction(u, 0.6) == pytest.approx(2 / 3)
    assert energy_vs_hover([0.0, hover, 2 * hover, -1.0], m, g) == pytest.approx(
        (0 + 1 + 2 ** 1.5 + 0) / 4)
    assert ground_fraction([0.0, 0.0005, 0.2, np.nan]) == pytest.approx(2 / 3)
    q = control_quality(u, [0.0, 0.3, 0.0], [10.0, 20.0, 5.0], m, g, 0.6)
    assert q["ess"] == {"p50": 10.0, "min": 5.0}
    assert set(q) == {"ess", "roughness", "saturated_fraction", "energy_vs_hover",
                      "ground_fraction"}


# -- the guide reference -----------------------------------------------------------------------

def reference_of(name, *overrides):
    cfg = load_config(SCENARIOS / f"{name}.toml", overrides)
    p = Planner(cfg)
    return cfg, p.reference, p.obstacles


def test_guide_drives_around_posts_at_its_clearance(cfg):
    c, ref, obstacles = reference_of("posts")
    assert isinstance(ref, GuideReference) and ref.found
    assert np.all(ref.path[:, 2] == 0.0)            # nothing to fly over: never leaves the ground
    gaps = [min(clearance(x, y, z, ob) for ob in obstacles) for x, y, z in ref.path]
    assert min(gaps) > 0.5 * c.planner.guide_clearance   # smoothing cuts corners, a little
    np.testing.assert_allclose(ref.sample([0.0])[0], [0, 0, 0, 0, 0, 0], atol=1e-12)
    end = ref.sample([ref.t_end + 1.0])[0]
    np.testing.assert_allclose(end[:3], c.scenario.goal, atol=1e-9)
    np.testing.assert_allclose(end[3:], 0.0, atol=1e-12)


def test_guide_velocity_integrates_to_its_position():
    _, ref, _ = reference_of("oblique_bar")
    t = np.linspace(0.0, ref.t_end + 0.5, 20001)
    out = ref.sample(t)
    dt = t[1] - t[0]
    travelled = np.cumsum(0.5 * (out[1:, 3:] + out[:-1, 3:]) * dt, axis=0)
    # a polyline every 2 cm with central-difference tangents: the two agree to a few mm
    np.testing.assert_allclose(out[1:, :3] - out[0, :3], travelled, atol=0.02)
    assert np.linalg.norm(travelled[-1] - (out[-1, :3] - out[0, :3])) < 0.01


def test_guide_flies_over_the_high_bar_and_through_the_gap():
    c, ref, obstacles = reference_of("high_bar")
    bar = obstacles[0]           # center (2, 0, 0.25), inflated radius 0.05 + 0.224 + 0.02
    top = bar[2] + bar[6] + bar[8]
    near = np.abs(ref.path[:, 0] - bar[0]) < 0.01
    assert np.all(ref.path[near, 2] >= top + c.planner.guide_clearance - 0.011)
    assert ref.path[:, 2].max() <= c.planner.guide_max_height + 1e-9
    assert ref.path[0, 2] == 0.0 and ref.path[-1, 2] == 0.0
    _, gap, _ = reference_of("gap")
    at_row = gap.path[np.argmin(np.abs(gap.path[:, 0] - 1.5))]
    assert 0.6 < at_row[1] < 0.9 and np.all(gap.path[:, 2] == 0.0)   # the gap, on the ground


def test_required_lift_and_ramp_by_hand():
    from twdrone_mav.settings import Obstacle
    bar = pack_obstacles([Obstacle(center=(1.0, 0.0, 0.2), axis=(0, 1, 0), radius=0.05)],
                         0.28, 0.35)
    post = pack_obstacles([Obstacle(center=(1.0, 0.0, 0.0), axis=(0, 0, 1), radius=0.05)],
                          0.28, 0.35)
    pts = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    lift = required_lift(pts, bar, 0.1, 1.0, 0.01)
    need = 0.2 + 0.05 + 0.5 * math.hypot(0.28, 0.35) + 0.1
    assert need <= lift[0] < need + 0.011 and lift[1] == 0.0
    assert required_lift(pts, post, 0.1, 1.0, 0.01)[0] == BLOCKED
    s = np.arange(5) * 0.1
    np.testing.assert_allclose(ramp(np.array([0, 0, 0.3, 0, 0.0]), s, 1.0),
                               [0.1, 0.2, 0.3, 0.2, 0.1], atol=1e-12)


def test_guide_off_is_the_papers_straight_line():
    _, ref, _ = reference_of("paper", "planner.guide=false")
    assert type(ref) is TrapezoidReference


# -- the scenario library -----------------------------------------------------------------------

def test_every_scenario_loads_with_an_expectation():
    files = sorted(SCENARIOS.glob("*.toml"))
    assert len(files) >= 6
    kinds = set()
    for f in files:
        c = load_config(f)
        assert c.expect.behaviour in ("drive", "fly") and c.expect.description, f.name
        assert c.vehicle.m == 0.938 and c.scenario.obstacles   # inherited, and its own obstacles
        kinds.add(c.expect.behaviour)
    assert kinds == {"drive", "fly"}


def test_extends_merges_tables_and_rejects_bad_files(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text((SCENARIOS.parent / "paper.toml").read_text())
    top = tmp_path / "top.toml"
    top.write_text('extends = "base.toml"\n[planner]\nK = 64\nk_aux = 8\n')
    c = load_config(top)
    assert c.planner.K == 64 and c.planner.horizon == 100 and len(c.scenario.obstacles) == 3
    loop = tmp_path / "loop.toml"
    loop.write_text('extends = "loop.toml"\n')
    with pytest.raises(ConfigError, match="deeper"):
        load_config(loop)
    missing = tmp_path / "missing.toml"
    missing.write_text('extends = "nope.toml"\n')
    with pytest.raises(ConfigError, match="not found"):
        load_config(missing)
    with pytest.raises(ConfigError, match="expect.behaviour"):
        load_config(top, ['expect.behaviour="hover"'])
    for bad in ("planner.ess_target=0", 'planner.temperature="hot"', "planner.noise_corr=1.0",
                "planner.smoothing_window=4", "planner.lambda_min=3e4"):
        with pytest.raises(ConfigError, match=bad.split("=")[0].split(".")[1]):
            load_config(top, [bad])


# -- anytime planning ---------------------------------------------------------------------------

def test_block_order_interleaves_the_two_priors():
    from twdrone_mav.planner.kernels import LANES, interleaved_blocks
    order = interleaved_blocks(1504, 300)           # 94 blocks, 19 around the aux prior
    assert sorted(order) == list(range(94))
    n_aux = 19
    for m in range(1, 95):
        aux = np.sum(order[:m] < n_aux)
        assert abs(aux - m * n_aux / 94) <= 1.0, m   # every prefix draws both in proportion
    assert LANES == 16


def test_anytime_prefix_replays_bit_for_bit_and_all_blocks_is_the_default(cfg):
    import time
    x = np.zeros(12)
    x[0], x[6] = 0.3, 0.2
    full, again, cut, replay = Planner(cfg), Planner(cfg), Planner(cfg), Planner(cfg)
    a = full.plan(x, 0.5, 3)
    b = again.plan(x, 0.5, 3, blocks=len(again.block_order))
    np.testing.assert_array_equal(a.u_seq, b.u_seq)
    assert a.stats["samples_used"] == cfg.planner.K
    c = cut.plan(x, 0.5, 3, deadline=time.perf_counter() - 1.0)   # already late: the minimum
    assert c.stats["blocks_used"] == cut.min_blocks < len(cut.block_order)
    assert c.stats["samples_used"] == 16 * cut.min_blocks
    assert np.count_nonzero(cut.weights) <= c.stats["samples_used"]   # the rest weigh nothing
    r = replay.plan(x, 0.5, 3, blocks=c.stats["blocks_used"])
    np.testing.assert_array_equal(c.u_seq, r.u_seq)
    assert cut.warm_start_crc() == replay.warm_start_crc()
    assert not np.array_equal(a.u_seq, c.u_seq)
