"""The occupancy map (model/occupancy.py), from first principles: the cells a ray crosses against
an exact segment-box test and a dense sampling of the line, occupied and free from repeated
frames, the half-life, the window that follows the vehicle, constant memory, and the inflation
against a brute-force dilation."""
import math

import numpy as np
import pytest

from twdrone_mav.model.occupancy import (FLAG_BLOCKED, FLAG_UNKNOWN, OccupancyConfig,
                                         OccupancyMap, blocked_at, known_at, structuring_element)
from twdrone_mav.settings_loader import ConfigError

SMALL = OccupancyConfig(size=(4.0, 4.0, 2.0), below=0.5, min_hit_z=-1e9)
RES = SMALL.resolution


def centres(m, mask):
    """World centres (K, 3) of the cells where mask is set."""
    return (np.argwhere(mask) + 0.5) * m.resolution + m.origin


def crossed_cells(m, o, p):
    """Every cell the segment o -> p passes through for a positive length (exact slab test of
    each cell of the segment's bounding box)."""
    o, p = np.asarray(o, float), np.asarray(p, float)
    d = p - o
    lo_c = np.floor((np.minimum(o, p) - m.origin) / RES).astype(int) - 1
    hi_c = np.floor((np.maximum(o, p) - m.origin) / RES).astype(int) + 1
    idx = np.stack(np.meshgrid(*[np.arange(lo_c[a], hi_c[a] + 1) for a in range(3)],
                               indexing="ij"), axis=-1).reshape(-1, 3)
    lo = m.origin + idx * RES
    hi = lo + RES
    t0, t1 = np.zeros(len(idx)), np.ones(len(idx))
    for a in range(3):
        if d[a] == 0:
            outside = ~((lo[:, a] <= o[a]) & (o[a] < hi[a]))
            t0[outside], t1[outside] = 1.0, 0.0
            continue
        ta, tb = (lo[:, a] - o[a]) / d[a], (hi[:, a] - o[a]) / d[a]
        t0, t1 = np.maximum(t0, np.minimum(ta, tb)), np.minimum(t1, np.maximum(ta, tb))
    return set(map(tuple, idx[t1 - t0 > 1e-12]))


def sampled_cells(m, o, p, n=200_000):
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.asarray(o) + s * (np.asarray(p) - np.asarray(o))
    c = np.floor((pts - m.origin) / RES).astype(np.int64)           # within the window: >= 0
    flat = np.unique((c[:, 0] * 1000 + c[:, 1]) * 1000 + c[:, 2])
    return set(zip((flat // 1_000_000).tolist(), (flat // 1000 % 1000).tolist(),
                   (flat % 1000).tolist()))


def cells_where(mask):
    return set(map(tuple, np.argwhere(mask)))


def test_a_single_ray_marks_the_cells_it_crosses_free_and_its_end_occupied():
    rng = np.random.default_rng(3)
    for _ in range(25):
        m = OccupancyMap(SMALL, 0.0)
        lo, hi = m.origin + 0.05, m.origin + np.array(m.shape) * RES - 0.05
        o, p = rng.uniform(lo, hi), rng.uniform(lo, hi)
        m.insert(o, [p], [True], 0.0)
        end = tuple(np.floor((p - m.origin) / RES).astype(int))
        exact = crossed_cells(m, o, p)
        free = cells_where(m.logodds == np.float32(SMALL.miss))
        assert cells_where(m.logodds == np.float32(SMALL.hit)) == {end}
        assert free == exact - {end}
        assert sampled_cells(m, o, p) <= exact            # the sampling finds no other cell
        assert len(exact - sampled_cells(m, o, p)) <= 2   # and misses at most corner clips
        assert cells_where(m.occupied) == {end} and m.blocked.sum() == 1


def test_a_max_range_ray_only_clears_and_a_ray_leaving_the_window_is_clipped():
    m = OccupancyMap(SMALL, 0.0)
    o, p = np.array([0.03, 0.02, 0.51]), np.array([1.43, 0.77, 0.33])
    m.insert(o, [p], [False], 0.0)
    assert cells_where(m.logodds < 0) == crossed_cells(m, o, p)   # the end cell too
    assert not m.occupied.any()
    m = OccupancyMap(SMALL, 0.0)
    far = np.array([9.03, 0.41, 0.52])                # 9 m out: beyond the window's edge at 2 m
    m.insert(o, [far], [True], 0.0)
    inside = {c for c in crossed_cells(m, o, far) if all(0 <= c[a] < m.shape[a] for a in range(3))}
    assert cells_where(m.logodds < 0) == inside and not m.occupied.any()
    assert max(c[0] for c in inside) == m.shape[0] - 1
    m = OccupancyMap(SMALL, 0.0)                      # a sensor outside the window looking in
    m.insert(-far, [p], [True], 0.0)
    assert cells_where(m.occupied) == {tuple(np.floor((p - m.origin) / RES).astype(int))}


def test_a_hit_wins_over_a_miss_in_one_frame_and_floor_hits_only_clear():
    m = OccupancyMap(SMALL, 0.0)
    o = np.array([0.05, 0.05, 0.55])
    m.insert(o, [[1.05, 0.05, 0.55], [1.85, 0.05, 0.55]], [True, True], 0.0)
    assert m.logodds_at(1.05, 0.05, 0.55) == pytest.approx(SMALL.hit)   # crossed by the second
    floor = OccupancyMap(OccupancyConfig(size=(4.0, 4.0, 2.0), below=0.5, min_hit_z=0.1), 0.0)
    floor.insert(o, [[1.05, 0.05, 0.05]], [True], 0.0)                  # below min_hit_z
    assert not floor.occupied.any() and floor.logodds_at(1.05, 0.05, 0.05) == 0.0
    assert floor.logodds_at(0.55, 0.05, 0.3) == pytest.approx(SMALL.miss)


def wall(x, y0=-1.0, y1=1.0, z0=0.1, z1=1.0, step=0.05):
    ys, zs = np.meshgrid(np.arange(y0, y1, step) + 0.013, np.arange(z0, z1, step) + 0.011)
    return np.column_stack([np.full(ys.size, x), ys.ravel(), zs.ravel()])


def test_a_wall_seen_repeatedly_is_occupied_and_seen_through_afterwards_is_free():
    m = OccupancyMap(SMALL, 0.0)
    o = np.array([-1.5, 0.0, 0.5])
    near, back = wall(0.53), wall(1.73, -1.7, 1.7, -0.2, 1.4)   # behind it, seen wider
    for _ in range(5):
        m.insert(o, near, np.ones(len(near), bool), 0.0)
    ends = set(map(tuple, np.floor((near - m.origin) / RES).astype(int)))
    assert cells_where(m.occupied) == ends
    assert all(m.logodds[c] == pytest.approx(min(5 * SMALL.hit, SMALL.clamp_max)) for c in ends)
    assert m.logodds_at(-0.5, 0.0, 0.5) <= SMALL.free_threshold          # seen free between
    frames = math.ceil((SMALL.clamp_max - SMALL.free_threshold) / -SMALL.miss)
    for _ in range(frames):                                             # the wall moved away
        m.insert(o, back, np.ones(len(back), bool), 0.0)
    assert not any(m.occupied[c] for c in ends)
    assert all(m.logodds[c] <= SMALL.free_threshold for c in ends)
    assert cells_where(m.occupied) == set(map(tuple, np.floor((back - m.origin) / RES).astype(int)))


def test_decay_halves_the_log_odds_after_one_half_life():
    cfg = OccupancyConfig(size=(4.0, 4.0, 2.0), below=0.5, half_life=2.0)
    m = OccupancyMap(cfg, 0.2, t=10.0)
    m.insert([0.05, 0.05, 0.55], [[1.05, 0.05, 0.55]], [True], 10.0)
    assert m.blocked.sum() == len(m.offsets)
    m.decay_to(12.0)
    assert m.logodds_at(1.05, 0.05, 0.55) == pytest.approx(cfg.hit / 2, rel=1e-6)
    assert m.logodds_at(0.55, 0.05, 0.55) == pytest.approx(cfg.miss / 2, rel=1e-6)
    # 0.425 is below occupied_threshold 0.5 and -0.2 above free_threshold -0.3: both unknown now
    assert not m.occupied.any() and not m.blocked.any() and not m.known.any()
    m.decay_to(14.0)
    assert m.logodds_at(1.05, 0.05, 0.55) == pytest.approx(cfg.hit / 4, rel=1e-6)
    m.decay_to(13.0)                                  # time going back changes nothing
    assert m.logodds_at(1.05, 0.05, 0.55) == pytest.approx(cfg.hit / 4, rel=1e-6)


def test_recentring_keeps_a_world_fixed_obstacle_in_place_and_drops_what_left():
    m = OccupancyMap(SMALL, 0.25)
    o = np.array([0.0, 0.0, 0.5])
    post = wall(1.25, -0.3, 0.3, 0.0, 1.2)
    for _ in range(3):
        m.insert(o, post, np.ones(len(post), bool), 0.0)
    before = {tuple(np.round(c, 6)) for c in centres(m, m.occupied)}
    blocked_before = {tuple(np.round(c, 6)) for c in centres(m, m.blocked)}
    assert not m.follow([0.9, 0.1, 0.0])              # within recentre_distance: stays
    assert m.follow([1.37, 0.0, 0.0])                 # beyond: moves by whole voxels
    assert np.allclose(m.origin / RES, np.round(m.origin / RES))
    after = {tuple(np.round(c, 6)) for c in centres(m, m.occupied)}
    assert after == before
    hi = m.origin + np.array(m.shape) * RES
    assert {tuple(np.round(c, 6)) for c in centres(m, m.blocked)} == \
        {c for c in blocked_before if np.all(np.array(c) > m.origin) and np.all(np.array(c) < hi)}
    kept = m.blocked.copy()
    m.rebuild_blocked()
    assert np.array_equal(kept, m.blocked)
    x, y, z = post[0]
    assert m.logodds_at(x, y, z) == pytest.approx(3 * SMALL.hit) and m.blocked_at(x, y, z)
    assert m.follow([20.0, 0.0, 0.0]) and not m.occupied.any() and not m.known.any()
    assert m.logodds_at(x, y, z) == 0.0 and not m.blocked_at(x, y, z)
    assert m.follow([0.0, 0.0, 0.0])                  # back: what was there is unknown now
    assert m.logodds_at(x, y, z) == 0.0 and not m.known_at(x, y, z) and not m.blocked.any()


def test_the_window_never_moves_vertically_and_its_top_is_blocked_for_the_planner():
    """The default window (3 m high, `below` 0.5 m): a vehicle that climbs from the ground to
    3 m and comes down again never moves it vertically, so a bar seen lying on the floor
    (z 0.1-0.2) is still held when it lands beside it (a window that followed the vehicle up
    dropped it: the sensed vehicle flew back down into what it had seen); a horizontal move
    keeps its height. The planner's flags above its top say blocked (the map holds nothing
    there: the top is the sensed vehicle's ceiling); beside the window and under it, unknown."""
    cfg = OccupancyConfig(min_hit_z=-1e9)
    m = OccupancyMap(cfg, 0.25)
    bar = wall(1.05, -0.5, 0.5, 0.1, 0.2)
    m.insert(np.array([0.0, 0.0, 0.15]), bar, np.ones(len(bar), bool), 0.0)
    x, y, z = bar[0]
    assert m.blocked_at(x, y, z) and m.origin[2] == pytest.approx(-0.5)
    for h in [*np.arange(0.0, 3.0 + 1e-9, 0.05), *np.arange(3.0, -0.1, -0.05)]:
        assert not m.follow([0.0, 0.0, h])
    assert m.blocked_at(x, y, z)
    assert m.follow([1.37, 0.0, 2.0]) and m.origin[2] == pytest.approx(-0.5)
    assert m.blocked_at(x, y, z)
    top = m.origin[2] + m.shape[2] * RES                  # 2.5 m
    cx, cy = m.origin[0:2] + 0.5 * np.array(m.shape[0:2]) * RES
    assert m.flags_at(cx, cy, top - 0.01) & FLAG_BLOCKED == 0
    assert m.flags_at(cx, cy, top + 0.01) == FLAG_BLOCKED | FLAG_UNKNOWN
    assert m.flags_at(cx, cy, top + 50.0) == FLAG_BLOCKED | FLAG_UNKNOWN
    assert m.flags_at(cx + 50.0, cy, 1.0) == FLAG_UNKNOWN          # beside: unknown, as before
    assert m.flags_at(cx, cy, m.origin[2] - 0.01) == FLAG_UNKNOWN  # under the floor too
    assert m.flags_at(cx, cy, math.nan) == FLAG_UNKNOWN


def planner_flags(m):
    """What the planner's flags must say, from blocked and known: FLAG_BLOCKED | FLAG_UNKNOWN."""
    return (m.blocked.astype(np.uint8) * FLAG_BLOCKED) | np.where(m.known == 0, FLAG_UNKNOWN, 0)


def test_the_planners_flags_say_blocked_and_unknown_after_every_change():
    """flags, the one byte the planner's kernels read, is blocked | unknown after a frame, after
    a decay that makes seen cells unknown again, after the window moves; and outside the window
    a point is unknown, not blocked."""
    cfg = OccupancyConfig(size=(4.0, 4.0, 2.0), below=0.5, min_hit_z=-1e9, half_life=0.5)
    m = OccupancyMap(cfg, 0.25)
    assert np.all(m.flags == FLAG_UNKNOWN)                       # nothing seen yet
    o = np.array([0.0, 0.0, 0.5])
    post = wall(1.25, -0.3, 0.3, 0.0, 1.2)
    for n in range(3):
        m.insert(o, post, np.ones(len(post), bool), 0.1 * n)
    assert m.blocked.any() and m.known.any()
    assert np.array_equal(m.flags, planner_flags(m))
    x, y, z = post[0]
    assert m.flags_at(x, y, z) & FLAG_BLOCKED and not m.flags_at(x, y, z) & FLAG_UNKNOWN
    assert m.flags_at(0.6, 0.0, 0.5) == 0                       # seen free, on the rays
    seen = m.known.sum()
    m.decay_to(10.0)                                            # 20 half-lives: unseen again
    assert m.known.sum() < seen and np.array_equal(m.flags, planner_flags(m))
    m.insert(o, post, np.ones(len(post), bool), 10.0)
    assert m.follow([1.37, 0.0, 0.0]) and np.array_equal(m.flags, planner_flags(m))
    assert m.flags_at(100.0, 0.0, 0.5) == FLAG_UNKNOWN          # outside the window


def test_a_map_no_planner_reads_keeps_no_flags_and_the_same_cells():
    """planner_flags False (the drawn map's mirror): the same cells as the planner's map, and no
    pass over the window for flags, which stay all unknown."""
    a, b = OccupancyMap(SMALL, 0.25), OccupancyMap(SMALL, 0.25, planner_flags=False)
    post = wall(1.25, -0.3, 0.3, 0.0, 1.2)
    for m in (a, b):
        m.insert(np.array([0.0, 0.0, 0.5]), post, np.ones(len(post), bool), 0.0)
    assert np.array_equal(a.occupied, b.occupied) and np.array_equal(a.blocked, b.blocked)
    assert np.array_equal(a.flags, planner_flags(a)) and np.all(b.flags == FLAG_UNKNOWN)


def test_memory_is_constant_across_ten_thousand_inserts_along_a_long_path():
    m = OccupancyMap(SMALL, 0.3)
    arrays = m.arrays()
    nbytes = {k: a.nbytes for k, a in arrays.items()}
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    moved = 0
    for n in range(10_000):
        pos = np.array([0.05 * n, 3.0 * math.sin(0.002 * n), 0.3])     # 500 m
        moved += m.follow(pos)
        r = rng.uniform(0.2, 3.0, len(dirs))
        m.insert(pos, pos + dirs * r[:, None], r < 2.5, n / 15.0)
        if n % 997 == 0:
            assert np.array_equal(m.flags, planner_flags(m))
    assert moved > 400 and m.occupied.any()
    assert all(m.arrays()[k] is a for k, a in arrays.items())          # the same buffers
    assert {k: a.nbytes for k, a in m.arrays().items()} == nbytes
    kept = m.blocked.copy()
    m.rebuild_blocked()
    assert np.array_equal(kept, m.blocked)              # the incremental inflation stayed exact


def brute_dilation(occupied, radius, half_height=None):
    occ = np.argwhere(occupied)
    idx = np.argwhere(np.ones(occupied.shape, bool))
    out = np.zeros(occupied.shape, bool)
    if len(occ) == 0:
        return out
    d = (idx[:, None, :] - occ[None, :, :]) * RES
    if half_height is None:
        near = np.sum(d * d, axis=2) <= radius ** 2 + 1e-9
    else:
        near = (np.sum(d[..., :2] ** 2, axis=2) <= radius ** 2 + 1e-9) & \
               (np.abs(d[..., 2]) <= half_height + 1e-9)
    out[tuple(idx[near.any(axis=1)].T)] = True
    return out


@pytest.mark.parametrize("radius, half_height", [(0.3, None), (0.25, None), (0.22, 0.35)])
def test_the_inflation_blocks_exactly_the_cells_within_r_of_an_occupied_cell(radius, half_height):
    cfg = OccupancyConfig(size=(2.0, 2.0, 1.0), below=0.5, min_hit_z=-1e9, half_life=1.0,
                          recentre_distance=0.5)
    m = OccupancyMap(cfg, radius, half_height)
    rng = np.random.default_rng(11)
    o = np.array([0.0, 0.0, 0.0])
    pts = rng.uniform(m.origin + 0.01, m.origin + np.array(m.shape) * RES - 0.01, (12, 3))
    m.insert(o, pts, np.ones(len(pts), bool), 0.0)
    assert m.occupied.sum() >= 8
    assert np.array_equal(m.blocked.astype(bool), brute_dilation(m.occupied, radius, half_height))
    m.insert(o, pts[:6], np.ones(6, bool), 0.3)       # these stay occupied, the others decay
    m.decay_to(0.8)
    assert 0 < m.occupied.sum() < 12
    assert np.array_equal(m.blocked.astype(bool), brute_dilation(m.occupied, radius, half_height))


def test_the_structuring_element_and_lookups():
    assert len(structuring_element(0.0, 0.1)) == 1
    assert len(structuring_element(0.1, 0.1)) == 7                  # the 6 face neighbours
    assert len(structuring_element(0.3, 0.1)) == 123
    assert len(structuring_element(0.1, 0.1, half_height=0.1)) == 15
    m = OccupancyMap(SMALL, 0.1)
    m.insert([0.05, 0.05, 0.55], [[1.05, 0.05, 0.55]], [True], 0.0)
    for x, y, z in ((1.05, 0.05, 0.55), (1.15, 0.05, 0.55), (1.05, 0.05, 0.45)):
        assert blocked_at(m.blocked, m.origin, RES, x, y, z)
    assert not blocked_at(m.blocked, m.origin, RES, 1.15, 0.15, 0.55)    # sqrt(2) cells away
    assert known_at(m.known, m.origin, RES, 0.5, 0.05, 0.55)             # seen free
    assert not known_at(m.known, m.origin, RES, 0.5, 1.0, 0.55)          # never seen
    for x, y, z in ((50.0, 0.0, 0.5), (math.nan, 0.0, 0.5), (0.0, 0.0, -9.0)):   # outside
        assert not blocked_at(m.blocked, m.origin, RES, x, y, z)
        assert not known_at(m.known, m.origin, RES, x, y, z)
        assert m.logodds_at(x, y, z) == 0.0
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        m.insert([0, 0, 0], [[1, 2]], [True], 0.0)


@pytest.mark.parametrize("change, message", [
    (dict(resolution=0.0), "sensing.map.resolution must be > 0"),
    (dict(size=(12.0, 12.05, 3.0)), "sensing.map.size y = 12.05 m is not a whole number"),
    (dict(size=(12.0, -1.0, 3.0)), r"sensing.map.size\[1\] must be > 0"),
    (dict(resolution=0.01), "voxels, over"),
    (dict(below=4.0), r"sensing.map.below must be in \[0.0, 3.0\]"),
    (dict(recentre_distance=5.0), r"sensing.map.recentre_distance must be in \[0.1, 3.0\]"),
    (dict(miss=0.4), "sensing.map.miss must be < 0"),
    (dict(free_threshold=0.2), "sensing.map.free_threshold must be in"),
    (dict(occupied_threshold=4.0), "sensing.map.occupied_threshold must be in"),
    (dict(half_life=-1.0), "sensing.map.half_life must be >= 0"),
    (dict(min_hit_z=math.nan), "sensing.map.min_hit_z must be a height"),
    (dict(min_hit_z=-math.inf), "sensing.map.min_hit_z must be a height"),
])
def test_the_config_says_which_key_is_wrong(change, message):
    with pytest.raises(ConfigError, match=message):
        OccupancyConfig(**change).check()
    assert OccupancyConfig(half_life=0.0).check().decay_factor(100.0) == 1.0   # 0: no decay
    assert OccupancyConfig().cells() == (120, 120, 30)
