"""The companion that sees (issue 32): range frames into its map, the planner around the map,
and the evidence (control/sensing.py; model/occupancy.py; the kernels' blocked cells)."""
from __future__ import annotations

import json
import math
import types
from pathlib import Path

import numpy as np

from helpers.childenv import lockstep_sim
from twdrone_mav.control.sensing import Sensing
from twdrone_mav.link.ranges import RangeFrame
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.sitl.sensors import RangeRing
from twdrone_mav.tools.harness import fly
from twdrone_mav.tools.replay import replay_log

ROOT = Path(__file__).resolve().parents[1]
WALL = Obstacle(type="box", center=(2.0, 0.0, 0.5), size=(0.2, 4.0, 3.0))
SENSED = ["sensing.enabled=true", "scenario.obstacles=[]"]


def _frame(x, world, t=0.1, **ring):
    """What the SITL's ring on a vehicle at state x sends of world (a RangeFrame as received)."""
    cfg = load_config(None, [f"sitl.range_ring.{k}={v}" for k, v in ring.items()])
    r = RangeRing(cfg.sitl.range_ring, cfg.vehicle, 0)
    f = r.frame(np.asarray(x, dtype=float), pack_obstacles(world, 0.0, 0.0), t)
    return RangeFrame(0.0, int(round(t * 1e6)), tuple(f["distances"]), f["increment_f"],
                      f["angle_offset"], f["min_distance"], f["max_distance"], f["frame"])


def test_off_takes_nothing_and_the_planner_has_no_map():
    cfg = load_config(None)
    planner = Planner(cfg)
    s = Sensing(cfg, planner)
    assert s.update([_frame(np.zeros(12), [WALL])], np.zeros(12)) is None
    assert planner.map_grid.size == 0 and s.summary() is None


def test_a_wall_seen_ahead_blocks_the_cells_there_and_the_planner_reads_them():
    cfg = load_config(None, SENSED)
    planner = Planner(cfg)
    s = Sensing(cfg, planner)
    rec = s.update([_frame(np.zeros(12), [WALL])], np.zeros(12))
    assert rec.points > 0 and len(rec.frames) == 1
    m = s.map
    assert planner.map_grid is m.flags
    assert m.blocked_at(1.95, 0.0, 0.1)        # on the wall's face, at the ring's height
    assert m.blocked_at(1.7, 0.0, 0.1)         # within the vehicle's inflation of it
    assert not m.blocked_at(1.0, 0.0, 0.1)     # seen free, between the vehicle and the wall
    assert not m.blocked_at(-1.0, 0.0, 0.1)    # behind: nothing within range
    assert s.summary()["frames"] == 1 and s.summary()["points"] == rec.points


def test_a_replay_inserting_the_logged_rows_builds_the_same_map():
    cfg = load_config(None, SENSED)
    live, again = Sensing(cfg, Planner(cfg)), Sensing(cfg, Planner(cfg))
    rows = []
    for k in range(30):   # driving along x past the wall's side at 0.3 m/s, yawing a little
        x = np.zeros(12)
        x[0], x[1], x[3] = 0.03 * k, 2.5, 0.02 * k
        rec = live.update([_frame(x, [WALL], t=0.1 * (k + 1))], x)
        rows.append(json.loads(json.dumps(rec.to_dict()))["frames"])   # as the log holds them
    for r in rows:
        again.insert_rows(r)
    assert np.array_equal(live.map.blocked, again.map.blocked)
    assert np.array_equal(live.map.logodds, again.map.logodds)
    assert np.array_equal(live.map.origin, again.map.origin)


def test_a_ring_pitched_to_drive_sees_the_floor_as_floor():
    """Pitched 0.4 rad nose down, the ring's forward rays meet the floor about 0.6 m ahead; placed
    with the whole attitude they end on the floor (the map clears it), not in a wall there."""
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))
    x = np.zeros(12)
    x[4] = 0.4
    f = _frame(x, [])
    assert f.distances[0] < f.max_cm   # the floor is what it hit
    s.update([f], x)
    assert not s.map.occupied.any() and not s.map.blocked.any()


def test_the_paper_scenario_told_nothing_is_flown_on_what_the_ring_sees():
    """In process on the SITL's plant: every obstacle hidden from the companion (the blind run
    collides: test_sitl_world.py); with the ring and the map the goal is reached untouched. In
    15 s, not the paper's 10: told nothing, it goes round what it sees before it can know the
    shorter way, and climbs over the bar only once it has seen the space above it free."""
    cfg = load_config(None, ["sitl.hide_scenario_obstacles=true", "sensing.enabled=true",
                             "scenario.duration=15"])
    r = fly(cfg, seed=1, sitl_profile=False)
    assert r.collisions == 0 and r.reached_goal


def test_a_sensed_lockstep_run_replays_bit_for_bit(tmp_path):
    """Over MAVLink in lockstep: the SITL's ring, the map built from it, every frame logged; the
    replay rebuilds the map from the log and reproduces every command bit for bit."""
    out = tmp_path / "run"
    done, summary = lockstep_sim(out, "sitl.hide_scenario_obstacles=true", "sensing.enabled=true",
                                 "sitl.range_ring.enabled=true", duration=4.0)
    assert summary["sensing"]["frames"] >= 35 and summary["sensing"]["points"] > 0
    run, log_summary, report = replay_log(out / "log.mcap")
    assert sum(1 for c in run.records if c.sensing is not None) >= 35
    assert report.replayed == report.matched > 0 and report.ok, report.diagnosis()
    assert math.isfinite(summary["sensing"]["update_ms_max"])
    # the posts the ring saw block the straight line: the guide was rebuilt, and replayed so
    rebuilt = [c for c in run.records if c.sensing is not None and c.sensing.replan is not None]
    assert summary["sensing"]["replans"] == len(rebuilt) >= 1
    assert all(c.sensing.replan.purpose == "map" for c in rebuilt)


def test_a_rebuild_that_found_no_way_is_said_over_mavlink_once_and_counted(tmp_path, monkeypatch):
    """The loop's wiring of a failed rebuild, over MAVLink in lockstep (the companion in process,
    the SITL a child): every rebuild on the map is made to find no way (the replanner's
    unplannable says "goal enclosed"; a world whose map proves it in time is not at hand). The
    companion sends the reason once, as a STATUSTEXT of severity WARNING on its link; each failed
    rebuild writes it in its cycle's record; the summary counts them per reason, as many as the
    records say; the reference flown stays the scenario's (no map change is taken)."""
    from test_control_goals import fly_with_goals
    from twdrone_mav.control import goals as real_goals, map_replan
    monkeypatch.setattr(map_replan, "run_goals", types.SimpleNamespace(
        reference_to=real_goals.reference_to, unplannable=lambda reference: "goal enclosed"))
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, True, ["sitl.hide_scenario_obstacles=true", "sensing.enabled=true",
                         "sitl.range_ring.enabled=true", "scenario.duration=4"],
        [(10 ** 9, (0.0, 0.0, 0.0))])                                   # a goal sent after the run
    said = [m for m in sent if m.get_type() == "STATUSTEXT"
            and m.text == "twdrone: map replan failed: goal enclosed"]
    assert len(said) == 1 and said[0].severity == 4                  # MAV_SEVERITY_WARNING
    failed = [r["sensing"]["replan_failed"] for r in records
              if (r.get("sensing") or {}).get("replan_failed")]
    assert len(failed) >= 2 and set(failed) == {"goal enclosed"}     # said once, counted each time
    assert result.sensing["replan_failures"] == {"goal enclosed": len(failed)}
    assert result.sensing["replans_failed"] == len(failed) and result.sensing["replans"] == 0
    assert not any((r.get("sensing") or {}).get("replan") for r in records)


def test_frames_older_than_their_cycle_are_dropped_and_no_frames_is_said(caplog):
    """A frame 0.3 s older than the state it would be placed with (the inbox filled while the
    pilot held the vehicle) is not placed with a pose that is not its own; sensing on with no
    frame for 2 s of vehicle time says so, once."""
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))
    old = _frame(np.zeros(12), [WALL], t=1.0)
    assert s.update([old], np.zeros(12), t=1.3) is None and s.stale == 1 and not s.map.occupied.any()
    assert s.update([_frame(np.zeros(12), [WALL], t=1.25)], np.zeros(12), t=1.3).points > 0
    quiet = Sensing(cfg, Planner(cfg))
    for k in range(150):
        quiet.update([], np.zeros(12), t=0.02 * k)
    assert caplog.text.count("no OBSTACLE_DISTANCE from the vehicle in 2 s") == 1
    assert quiet.summary()["frames"] == 0 and s.summary()["stale_frames_dropped"] == 1


def _post_row_and_walker(walker: bool):
    """The movers Sensing tracks while the vehicle drives 0.5 m/s along a row of thin posts
    (r 0.05 m, 0.3 m apart, 1 m to its side: a courses' "wall") for 6 s, ring frames at 10 Hz;
    with walker, a person-sized post also crosses the free space ahead of it at 1.2 m/s."""
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))
    posts = [Obstacle(type="cylinder", center=(1.9, y, 0.0), axis=(0, 0, 1), radius=0.05)
             for y in np.arange(-4.0, 4.01, 0.3)]
    seen = []
    for k in range(60):
        t = 0.1 * k
        x = np.zeros(12)
        x[1], x[7] = -1.5 + 0.5 * t, 0.5
        x[3] = math.pi / 2                       # heading along the row (+y)
        world = list(posts)
        if walker:
            world.append(Obstacle(type="cylinder", center=(-1.5 + 1.2 * t, 2.0, 0.0),
                                  axis=(0, 0, 1), radius=0.25))
        s.update([_frame(x, world, t)], x, t)
        s.track(None, t)
        seen.append(len(s.planner.movers))
    return seen


def test_a_row_of_posts_driven_past_is_no_mover_and_a_walker_beside_it_is_one():
    """The ring's returns off a row of thin posts slide along it as the vehicle moves (each
    sector reports its nearest return at the sector's centre, which lands in the free cells
    between the posts): the tracker must not take that for a walker (a false mover blocks the
    way: the tuning courses' wall collisions), yet still track one crossing in free space."""
    assert max(_post_row_and_walker(False)) == 0
    assert max(_post_row_and_walker(True)[20:]) >= 1


def test_the_maps_warm_up_compiles_every_kernel_a_run_then_calls():
    """A kernel first compiled in flight outlasts the autopilot's setpoint timeout (a fresh
    install's first sensed real-time run was landed by PX4's offboard-loss failsafe: the decay
    was compiled at the first frame after the first). After Sensing's warm-up, frames at later
    times (the decay), a hit that later fades, and a move of the window compile nothing new, nor
    does the guide's rebuild on the map (the replanner's warm-up: a first rebuild in flight took
    2.2 s on a cold cache)."""
    from numba.core.registry import CPUDispatcher
    from twdrone_mav.model import occupancy_kernels
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))           # warms the map's kernels up

    def signatures():
        return {n: len(d.signatures) for n, d in vars(occupancy_kernels).items()
                if isinstance(d, CPUDispatcher)}
    before = signatures()
    from twdrone_mav.planner import guide_grid, guide_map, guide_search
    guides = lambda: {f"{m.__name__}.{n}": len(d.signatures)  # noqa: E731 - the guide's own kernels
                      for m in (guide_map, guide_search, guide_grid) for n, d in vars(m).items()
                      if isinstance(d, CPUDispatcher) and d.py_func.__module__ == m.__name__}
    guides_before = guides()
    for k in range(1, 30):
        x = np.zeros(12)
        x[0] = 0.2 * k                      # 5.8 m: the window moves
        s.update([_frame(x, [WALL], 0.5 * k)], x, 0.5 * k)
    assert s.summary()["frames"] == 29
    from twdrone_mav.planner.guide_map import MapSnapshot
    reference, _, _ = s.replanner._build(np.array([5.8, 0.0, 0.0]), np.array([9.0, 0.0, 0.0]),
                                         np.zeros(3), MapSnapshot.of(s.map))   # round the wall
    assert reference is not None
    assert signatures() == before, {n: (before.get(n), c) for n, c in signatures().items()}
    assert guides() == guides_before, {n: (guides_before.get(n), c) for n, c in guides().items()}


def test_a_rebuild_that_failed_is_written_in_its_cycles_record():
    """The reason a rebuild on the map found no path goes into that cycle's SensingRecord (the
    MCAP log keeps why, not only the count), and reads back from the log's dict."""
    from twdrone_mav.evidence.record import SensingRecord
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))

    def failing_step(occupancy_map, x, t_plan):
        s.replanner.failed_now = "goal enclosed"
        return None, True
    s.replanner.step = failing_step
    rec = s.replan(None, np.zeros(12), 1.0)
    assert rec.replan_failed == "goal enclosed" and rec.map_taken and rec.replan is None
    assert SensingRecord.from_dict(json.loads(json.dumps(rec.to_dict()))).replan_failed == \
        "goal enclosed"
    s.replanner.step = lambda occupancy_map, x, t_plan: (None, False)
    s.replanner.failed_now = None
    assert s.replan(None, np.zeros(12), 1.5) is None     # nothing happened: no record
    s.close()
