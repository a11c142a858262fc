"""Install and run anywhere (issue 12): bundled configs, paths against the user's working
directory, a SITL that dies early, and the wheel installed into a fresh venv and run from an
empty directory.

The wheel test builds the wheel from a copy of this checkout (pip's usual isolated build, so it
needs what `pip install -e .` needs), installs it with --no-deps into a new venv whose only view
of the dependencies is a .pth line to this environment's site-packages (no network, and no
editable twdrone_mav: a .pth-added folder's own .pth files are not run), and runs `twdrone sim`
there on a short scenario.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from twdrone_mav.cli import build_parser, resolve_paths
from twdrone_mav.settings import (CONFIG_DIR, DEFAULT_CONFIG, ConfigError, load_config,
                                  resolve_config)

REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
# a short run that reaches its goal: 0.3 m on open ground in 3 s, few samples
QUICK = ["--quiet", "--no-plots", "--set", "scenario.duration=3", "--set", "planner.K=256",
         "--set", "planner.k_aux=64", "--set", "scenario.goal=[0.3, 0.0, 0.0]",
         "--set", "scenario.obstacles=[]"]


# -- bundled configs and paths -------------------------------------------------------------------
def test_bundled_configs_resolve_by_name_and_paths_against_the_cwd(tmp_path, monkeypatch):
    assert resolve_config(None) == DEFAULT_CONFIG and DEFAULT_CONFIG.is_file()
    assert resolve_config("paper_literal") == CONFIG_DIR / "paper_literal.toml"
    assert resolve_config("paper_literal.toml") == CONFIG_DIR / "paper_literal.toml"
    scenarios = sorted((CONFIG_DIR / "scenarios").glob("*.toml"))  # the scenario library
    assert scenarios
    for scenario in scenarios:
        assert resolve_config(f"scenarios/{scenario.stem}") == scenario
        top = CONFIG_DIR / scenario.name  # a top-level config of the same name comes first
        assert resolve_config(scenario.stem) == (top if top.is_file() else scenario)
        load_config(f"scenarios/{scenario.stem}")  # extends= resolves inside the package too
    # a file of the user's, relative to the working directory, wins over a bundled name
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper_literal.toml").write_text(DEFAULT_CONFIG.read_text())
    assert resolve_config("paper_literal.toml") == tmp_path / "paper_literal.toml"
    with pytest.raises(ConfigError, match=r"nowhere\.toml.*bundled: cases/air_goal_beyond_bar, cases/bar_before_goal, "
                       r"cases/wall_opening_aside, maps/room, paper, paper_literal"):
        load_config("nowhere.toml")


def test_cli_paths_become_absolute_against_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.toml").write_text(DEFAULT_CONFIG.read_text())
    args = build_parser().parse_args(["sim", "--config", "mine.toml", "--out", "runs/x"])
    resolve_paths(args)
    assert args.config == str(tmp_path / "mine.toml") and args.out == str(tmp_path / "runs" / "x")
    args = build_parser().parse_args(["sitl", "--truth", "t.json"])
    resolve_paths(args)
    assert args.truth == str(tmp_path / "t.json") and args.config == str(DEFAULT_CONFIG)
    args = build_parser().parse_args(["replay", "a/log.mcap", "--repair", "b.mcap"])
    resolve_paths(args)
    assert (args.log, args.repair) == (str(tmp_path / "a" / "log.mcap"), str(tmp_path / "b.mcap"))


def test_sim_from_another_directory_names_a_sitl_that_died(tmp_path):
    """The SITL cannot write its truth file (a folder is in the way), so it dies after it said it
    was listening: `twdrone sim` says so, with its log's tail, not "no HEARTBEAT"."""
    (tmp_path / "runs" / "x" / "sitl_truth.json").mkdir(parents=True)
    proc = subprocess.run([*CLI, "sim", "--out", "runs/x", *QUICK], cwd=tmp_path,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 1, proc.stderr[-3000:]
    # the error is the first line that is not progress ("twdrone: still searching ...", when the
    # guide's search is slow on a loaded machine)
    err = "\n".join(line for line in proc.stderr.splitlines() if not line.startswith("twdrone: "))
    assert err.startswith("SitlError: the bundled SITL exited early with code 1"), err[-3000:]
    assert "IsADirectoryError" in err and str(tmp_path / "runs" / "x" / "sitl.log") in err, err


# -- the wheel, in a fresh venv, from an empty directory -----------------------------------------
def _copy_tree(dst: Path) -> None:
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, dst / name)
    for name in ("twdrone_mav", "sitl", "config"):
        shutil.copytree(REPO / name, dst / name, ignore=skip)


def test_wheel_installs_and_sims_from_an_empty_directory(tmp_path):
    src, dist, venv, work = (tmp_path / n for n in ("src", "dist", "venv", "work"))
    src.mkdir(), work.mkdir()
    _copy_tree(src)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = dist.glob("twdrone_mav-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"twdrone_mav"}, f"the wheel installs other top-level names: {sorted(top)}"
    for toml in CONFIG_DIR.rglob("*.toml"):  # every bundled config, scenarios included
        assert f"twdrone_mav/config/{toml.relative_to(CONFIG_DIR).as_posix()}" in names
    for mesh in CONFIG_DIR.rglob("*.stl"):   # the maps the bundled configs name
        assert f"twdrone_mav/config/{mesh.relative_to(CONFIG_DIR).as_posix()}" in names
    assert "twdrone_mav/sitl/__main__.py" in names

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.check_output(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "_test_dependencies.pth").write_text("\n".join(sorted(deps)) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                    "--no-index", str(wheel)], check=True, capture_output=True, timeout=300)

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    where = subprocess.check_output([py, "-c", "import twdrone_mav; print(twdrone_mav.__file__)"],
                                    cwd=work, env=env, text=True).strip()
    assert Path(where).is_relative_to(venv), f"twdrone_mav came from {where}, not the wheel"
    proc = subprocess.run([venv / "bin" / "twdrone", "sim", "--out", "runs/x", *QUICK], cwd=work,
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = work / "runs" / "x"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["source"] == "sitl ground truth" and summary["reached_goal"], summary
    assert (out / "log.mcap").stat().st_size > 0 and (out / "sitl_truth.json").is_file()
    assert sorted(p.name for p in work.iterdir()) == ["runs"]  # nothing else written in the cwd
