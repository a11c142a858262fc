"""`twdrone courses`: certified, deterministic courses that the sim and the sweep accept."""
import json

import numpy as np
import pytest

from twdrone_mav.cli import build_parser, main
from twdrone_mav.model.obstacles import clearance, pack_obstacles
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.tools.courses import KINDS, certify, draw
from twdrone_mav.tools.sweep import jobs_for

N = len(KINDS)


def courses(tmp_path, seed, n=N):
    out = tmp_path / f"seed{seed}"
    assert main(["courses", "--seed", str(seed), "--n", str(n), "--out", str(out)]) == 0
    return out


def texts(folder):
    return {p.name: p.read_text() for p in sorted(folder.glob("*.toml"))}


def test_same_seed_same_files_other_seed_other_files(tmp_path):
    a, b, c = courses(tmp_path / "a", 5), courses(tmp_path / "b", 5), courses(tmp_path / "c", 6)
    assert texts(a) == texts(b) and len(texts(a)) == N
    assert texts(a).keys() == texts(c).keys() and texts(a) != texts(c)
    strip = lambda d: [{**x, "certificate": {k: v for k, v in x["certificate"].items() if k != "build_ms"}}
                       for x in json.loads((d / "courses.json").read_text())["courses"]]
    assert strip(a) == strip(b)


def test_every_kind_is_written_certified_and_loads_from_anywhere(tmp_path):
    out = courses(tmp_path, 11)
    meta = json.loads((out / "courses.json").read_text())
    assert [c["kind"] for c in meta["courses"]] == list(KINDS)
    base = load_config("paper")
    for c in meta["courses"]:
        cfg = load_config(out / f"{c['name']}.toml")   # extends the bundled paper by name
        assert cfg.vehicle == base.vehicle and cfg.planner == base.planner
        assert 2 <= len(cfg.scenario.obstacles) <= 200
        assert c["certificate"]["found"] and c["certificate"]["path_length_m"] > 0
        assert cfg.expect.behaviour == c["expect"] == (
            "fly" if c["certificate"]["max_height_m"] > 0 else "drive")
        again = certify(cfg)   # the certificate is the guide's search on the file as written
        assert again["found"] and again["path_length_m"] == c["certificate"]["path_length_m"]
        v, p = cfg.vehicle, cfg.planner
        packed = pack_obstacles(cfg.scenario.obstacles, v.d, v.l, p.obstacle_margin)
        for end in (cfg.scenario.start, cfg.scenario.goal):   # never inside an inflated obstacle
            assert min(clearance(*end, ob) for ob in packed) >= p.guide_clearance
        assert cfg.scenario.goal[2] <= cfg.goals.max_altitude
    kinds = {c["kind"]: c for c in meta["courses"]}
    assert kinds["air_goal"]["goal"][2] >= 0.3 and kinds["air_goal"]["expect"] == "fly"
    assert kinds["bars_over"]["expect"] == "fly" and kinds["bars_under"]["expect"] == "drive"
    assert kinds["wall"]["expect"] == "drive" and kinds["wall"]["obstacles"] >= 40
    assert kinds["box_wall"]["expect"] == "drive"   # higher than guide_ceiling: round it
    types = {c["kind"]: {ob.type for ob in load_config(out / f"{c['name']}.toml").scenario.obstacles}
             for c in meta["courses"]}
    assert types["boxes"] == types["box_wall"] == {"box"} and "box" in types["table"]
    args = build_parser().parse_args(["sweep", "--scenarios", str(out), "--seeds", "0", "--out",
                                      str(tmp_path / "sweep")])
    jobs = jobs_for(args)   # the sweep reads them, with their expectations
    assert [j["expect"] for j in jobs] == [c["expect"] for c in meta["courses"]]


def test_a_walls_only_opening_lies_within_4_m_of_the_line():
    for seed in range(30):
        goal, obs = draw("wall", np.random.default_rng([seed]), 1.5)
        g = np.asarray(goal[:2]) / np.linalg.norm(goal[:2])
        offsets = np.sort([g[0] * o["center"][1] - g[1] * o["center"][0] for o in obs])
        gaps = np.diff(offsets)
        assert (gaps > 1.0).sum() == 1 and gaps.max() == pytest.approx(1.2, abs=1e-6)
        opening = offsets[np.argmax(gaps)] + 0.6
        assert abs(opening) <= 4.0 and offsets[0] < -7.5 and offsets[-1] > 7.5


def test_a_box_walls_only_opening_lies_within_4_m_of_the_line_and_a_table_stands_on_it():
    for seed in range(30):
        goal, obs = draw("box_wall", np.random.default_rng([seed]), 1.5)
        g = np.asarray(goal[:2]) / np.linalg.norm(goal[:2])
        # each box's extent across the line: its centre's offset +- half its size along y
        spans = sorted((g[0] * o["center"][1] - g[1] * o["center"][0] - o["size"][1] / 2,
                        g[0] * o["center"][1] - g[1] * o["center"][0] + o["size"][1] / 2)
                       for o in obs)
        assert len(spans) == 2 and spans[0][0] == pytest.approx(-8.0) and spans[1][1] == \
            pytest.approx(8.0)
        opening = (spans[0][1] + spans[1][0]) / 2
        assert 0.9 <= spans[1][0] - spans[0][1] <= 1.4 and abs(opening) <= 4.0
        assert all(o["size"][2] > 2.0 for o in obs)
        goal, obs = draw("table", np.random.default_rng([seed]), 1.5)
        top, legs = obs[0], obs[1:5]
        assert all(abs(leg["size"][2] - (top["center"][2] - 0.02)) < 1e-9 for leg in legs)
        assert 0.6 <= top["center"][2] - 0.02 <= 0.9


def test_bad_arguments_are_errors(tmp_path, capsys):
    assert main(["courses", "--seed", "1", "--n", "0", "--out", str(tmp_path)]) == 1
    assert "--n must be >= 1" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="unknown course kind"):
        draw("maze", np.random.default_rng(0), 1.5)


def test_extends_names_a_bundled_config_from_anywhere(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('extends = "scenarios/beam"\n[scenario]\ngoal = [4.0, 0.0, 0.0]\n')
    cfg = load_config(f)
    assert cfg.scenario.goal == (4.0, 0.0, 0.0) and cfg.expect.behaviour == "fly"
    assert cfg.scenario.obstacles == load_config("scenarios/beam").scenario.obstacles
    f.write_text('extends = "nothere"\n')
    with pytest.raises(ConfigError, match="'nothere' not found"):
        load_config(f)


def test_an_obstacle_holding_the_start_or_the_goal_is_left_out():
    from twdrone_mav.tools.courses import _bar, _keep_ends_free, _post
    base = load_config("paper")
    obs = [_post(0.1, 0.0, 0.05), _post(3.0, 0.3, 0.05), _post(1.5, 0.5, 0.05),
           _bar(1.5, 0.0, 0.8, (0.0, 1.0, 0.0), 0.05)]   # the bar is 0.8 m up: above the start
    assert _keep_ends_free(base, [3.0, 0.0, 0.0], obs) == obs[2:]
    assert _keep_ends_free(base, [1.5, 0.0, 0.75], obs) == obs[1:3]   # a goal in the air at the bar
