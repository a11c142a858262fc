"""The README is a user's: short, with the sections a user looks for, and every claim in it that
can be run cheaply is run here. The quick start's test command is CI's, the Python example runs,
the minimal vehicle config loads (with --set overrides) and flies in process, every command named
exists with the flags named beside it, the defaults quoted are the code's, every number in the
Results section is one of docs/results.md, and every dependency in pyproject.toml is justified.

Each check is a function that returns its problems, so that the last test can feed it a broken
README and see it fail."""
from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import tomllib
from pathlib import Path

import pytest

from twdrone_mav.cli import build_parser
from twdrone_mav.settings import load_config, resolve_config

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
MAX_LINES = 250
SECTIONS = ("Quick start", "Install", "Commands", "Concepts", "Safety", "Flying a real vehicle",
            "Python API", "Results", "Licence and citation")


def _text() -> str:
    return README.read_text()


def _sections(text: str) -> dict[str, str]:
    """## heading -> its body (up to the next ## heading); "" -> what comes before the first."""
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    out = {"": parts[0]}
    for name, body in zip(parts[1::2], parts[2::2]):
        out[name.strip()] = body
    return out


def _blocks(body: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", body, flags=re.S | re.M)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


# -- the checks --------------------------------------------------------------------------------
def structure_problems(text: str) -> list[str]:
    problems = []
    n = len(text.splitlines())
    if n > MAX_LINES:
        problems.append(f"README.md has {n} lines, over {MAX_LINES}")
    sections = _sections(text)
    problems += [f"no section '## {name}'" for name in SECTIONS if name not in sections]
    intro = re.sub(r"^# .*$", "", sections[""], flags=re.M).strip()
    if len(intro) < 200:
        problems.append("no paragraph saying what it is before the first section")
    return problems


def ci_test_command() -> str:
    """The line of .ci/run that installs and runs the tests (its flags after `pytest` dropped)."""
    for line in (REPO / ".ci" / "run").read_text().splitlines():
        if line.startswith("python3 -m venv") and "-m pytest" in line:
            return line[:line.index("-m pytest") + len("-m pytest")]
    raise AssertionError(".ci/run has no line that makes a venv and runs pytest")


def quick_start_problems(text: str) -> list[str]:
    body = _sections(text).get("Quick start", "")
    blocks = _blocks(body, "sh")
    if len(blocks) != 1:
        return [f"the quick start has {len(blocks)} sh blocks, not one"]
    commands = [ln for ln in blocks[0].splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(commands) != 2:
        return [f"the quick start has {len(commands)} commands, not two: {commands}"]
    problems = []
    sim, tests = commands
    if not (sim.startswith("python3 -m venv .venv && ") and " -e . " in sim and "twdrone sim" in sim):
        problems.append(f"the first command does not install the checkout and run `twdrone sim`: {sim}")
    if tests != ci_test_command():
        problems.append(f"the second command is not .ci/run's: {tests!r} vs {ci_test_command()!r}")
    return problems


COMMAND_LINE = re.compile(r"^- `twdrone (\w+)`(.*)$", flags=re.M)


def commands_problems(text: str) -> list[str]:
    body = _sections(text).get("Commands", "")
    parsers = _subparsers(build_parser())
    named = {}
    for name, rest in COMMAND_LINE.findall(body):
        named[name] = rest
    problems = [f"`twdrone {n}` is not a command of twdrone_mav/cli.py" for n in named if n not in parsers]
    problems += [f"`twdrone {n}` is missing from the Commands section" for n in parsers if n not in named]
    for name, rest in named.items():
        if name not in parsers:
            continue
        options = {o for a in parsers[name]._actions for o in a.option_strings}
        problems += [f"`twdrone {name}` has no flag {flag}" for flag in re.findall(r"--[a-z][a-z-]*", rest)
                     if flag not in options]
    return problems


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading (as tests/test_results_doc.py reads them)."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _results_sections(results: str) -> dict[str, str]:
    """anchor -> the text under that heading of docs/results.md, its subsections included."""
    lines = results.splitlines()
    heads = [(i, len(m.group(1)), m.group(2)) for i, ln in enumerate(lines)
             if (m := re.match(r"^(#+) (.+)$", ln))]
    out = {}
    for n, (i, level, title) in enumerate(heads):
        end = next((j for j, lv, _ in heads[n + 1:] if lv <= level), len(lines))
        out[_anchor(title)] = "\n".join(lines[i:end])
    return out


def results_problems(text: str) -> list[str]:
    """Three results, each linking the sections of docs/results.md it is copied from; every
    number, date and commit of a result is found in those sections."""
    body = _sections(text).get("Results", "")
    sections = _results_sections((REPO / "docs" / "results.md").read_text())
    problems = []
    bullets = re.findall(r"^- (.+)$", body, flags=re.M)
    if len(bullets) != 3:
        problems.append(f"the Results section has {len(bullets)} results, not three")
    if "(docs/results.md)" not in body:
        problems.append("the Results section does not link docs/results.md")
    for bullet in bullets:
        anchors = re.findall(r"\(docs/results\.md#([\w-]+)\)", bullet)
        if not anchors or any(a not in sections for a in anchors):
            problems.append(f"a result links no section of docs/results.md that exists: {bullet[:60]}")
            continue
        source = "\n".join(sections[a] for a in anchors)
        prose = re.sub(r"\]\([^)]*\)", "]", bullet)             # link targets are not claims
        tokens = re.findall(r"\d{4}-\d{2}-\d{2}|\b[0-9a-f]{7}\b(?='s planner)", prose)
        prose = re.sub(r"\d{4}-\d{2}-\d{2}|\b[0-9a-f]{7}\b(?='s planner)", "", prose)
        tokens += re.findall(r"\d+(?:\.\d+)?(?:/\d+)?", prose)
        for token in tokens:
            if not re.search(rf"(?<![\w.]){re.escape(token)}(?![\d]|\.\d)", source):
                problems.append(f"{token} of the Results section is not in docs/results.md "
                                f"#{', #'.join(anchors)}")
    return problems


def dependency_problems(text: str) -> list[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    table = _sections(text).get("Install", "")
    rows = [ln.split("|")[1] for ln in table.splitlines() if ln.startswith("| ") and "---" not in ln]
    listed = " ".join(rows)
    wanted = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        wanted += extra
    names = {re.split(r"[<>=\[ ;]", req, maxsplit=1)[0] for req in wanted}
    problems = [f"{n} (pyproject.toml) is not justified in the README's Install table" for n in sorted(names)
                if not re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", listed)]
    for extra in project["optional-dependencies"]:
        if f"`{extra}`" not in table:
            problems.append(f"the extra `{extra}` is not named in the Install section")
    return problems


# -- the tests ---------------------------------------------------------------------------------
def test_readme_is_short_and_has_the_sections():
    assert not structure_problems(_text())


def test_quick_start_is_two_commands_and_the_second_is_what_ci_runs():
    assert not quick_start_problems(_text())


def test_every_command_named_exists_with_its_flags():
    assert not commands_problems(_text())


def test_results_are_three_lines_copied_from_results_md():
    assert not results_problems(_text())


def test_every_dependency_is_justified():
    assert not dependency_problems(_text())


def test_the_python_api_example_runs():
    (code,) = _blocks(_sections(_text())["Python API"], "python")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md (Python API)", "exec"), {"__name__": "readme_example"})
    assert out.getvalue().startswith("True "), out.getvalue()


def _vehicle_config(tmp_path) -> Path:
    (snippet,) = _blocks(_sections(_text())["Flying a real vehicle"], "toml")
    path = tmp_path / "vehicle.toml"
    path.write_text(snippet)
    return path


def test_the_minimal_vehicle_config_loads_with_overrides_and_flies(tmp_path):
    from twdrone_mav.tools.harness import run_closed_loop

    body = _sections(_text())["Flying a real vehicle"]
    path = _vehicle_config(tmp_path)
    cfg = load_config(str(path))
    assert cfg.link.autopilot in ("px4", "ardupilot") and cfg.link.output == "attitude"
    assert cfg.link.connection.startswith("/dev/") and cfg.link.configure_autopilot is False
    assert cfg.planner.thrust_max <= cfg.vehicle.thrust_max
    # the --set shown beside it, and the --connect the commands pass
    (override,) = re.findall(r"`--set ([^`]+)`", body)
    key, value = override.split("=")
    cfg2 = load_config(str(path), [override, 'link.connection="udpin:0.0.0.0:14540"'])
    assert getattr(cfg2.safety, key.split(".")[1]) == float(value) != getattr(cfg.safety, key.split(".")[1])
    # the commands shown use it
    for sub in ("check", "run"):
        assert f"twdrone {sub} --config vehicle.toml --connect /dev/ttyAMA0:921600" in body
    # it flies: in process, on the SITL's plant of that vehicle
    result = run_closed_loop(cfg, seed=0)
    assert result.success, (result.final_distance, result.collisions)


def test_the_set_examples_and_bundled_names_load():
    text = _text()
    examples = [shlex.split(s)[0] for s in re.findall(r"`--set ([^`]+)`", text) if s != "key=value"]
    assert len(examples) >= 3, examples
    for item in examples:
        load_config(None, [item])
    for name in re.findall(r"`((?:paper|paper_literal|scenarios/\w+|maps/\w+))`", text):
        assert resolve_config(name).is_file(), name


def test_the_defaults_the_readme_quotes_are_the_codes():
    from twdrone_mav.control.decisions import TELEMETRY_LOST_S
    from twdrone_mav.model.dynamics import switch_altitude

    text = " ".join(_text().split())
    cfg = load_config()
    v, p, s = cfg.vehicle, cfg.planner, cfg.safety
    claims = {
        "Every 20 ms (`planner.dt`)": p.dt == 0.02,
        "K = 1500 samples over T = 100 steps (2 s)": (p.K, p.horizon, round(p.horizon * p.dt, 9)) == (1500, 100, 2.0),
        "300 of them (`planner.k_aux`)": p.k_aux == 300,
        "a collision cost of 1e6": p.w_obs == 1e6,
        "0.126 m for the paper's vehicle": round(v.alpha * switch_altitude(v.d, v.l), 3) == 0.126,
        "`safety.min_battery_start` (20 %)": s.min_battery_start == 0.2,
        "back to the start at 15 %, land where it is at 8 %": (s.battery_return, s.battery_land) == (0.15, 0.08),
        "25 late plans in a row (`planner.max_consecutive_overruns`)": p.max_consecutive_overruns == 25,
        "and after 1 s land and disarm": TELEMETRY_LOST_S == 1.0,
    }
    missing = [c for c in claims if c not in text]
    wrong = [c for c, ok in claims.items() if not ok]
    assert not missing and not wrong, (missing, wrong)


def test_the_named_paths_exist():
    text = _text()
    named = set(re.findall(r"`((?:twdrone_mav|config|docs|tests|benchmarks|sitl|\.ci)/[\w./-]+)`", text))
    assert named, "no paths found: the pattern is wrong"
    missing = sorted(p for p in named if not (REPO / p.rstrip("/")).exists())
    assert not missing, missing


def test_the_figures_the_quick_start_names_are_written():
    plots = (REPO / "twdrone_mav" / "evidence" / "plots.py").read_text()
    names = re.findall(r"`(\w+\.png)`", _sections(_text())["Quick start"])
    assert names and all(f'"{n}"' in plots for n in names), names


def test_python_version_and_licence_are_pyprojects():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    text = _text()
    assert project["requires-python"] == ">=3.11" and "Python >= 3.11" in text
    assert project["license"] == {"text": "MIT"}
    assert _sections(text)["Licence and citation"].lstrip().startswith("MIT")


def test_the_citation_names_the_paper_of_the_intro():
    sections = _sections(_text())
    (bib,) = _blocks(sections["Licence and citation"], "bibtex")
    title = re.search(r"title\s*=\s*\{(.+?)\},", bib).group(1)
    assert f"*{title}*" in " ".join(sections[""].split())
    surnames = re.findall(r"(\w+), \w+", re.search(r"author\s*=\s*\{(.+?)\}", bib).group(1))
    assert surnames == ["Kojima", "Honda", "Nakano", "Yamada"]
    assert "(Kojima, Honda, Nakano, Yamada)" in sections[""]


def test_the_papers_ablation_as_docs_concepts_states_it():
    """docs/concepts.md: with the guide the default config reaches the goal without aux samples
    (k_aux = 0), flying; the paper's MPPI taken literally does not reach it either way."""
    from twdrone_mav.tools.harness import run_closed_loop

    concepts = " ".join((REPO / "docs" / "concepts.md").read_text().split())
    assert "the default config still takes off and reaches the goal without aux samples" in concepts
    no_aux = run_closed_loop(load_config(None, ["planner.k_aux=0"]), seed=0)
    assert no_aux.success and no_aux.flight_time > 0.5, (no_aux.final_distance, no_aux.flight_time)
    literal = run_closed_loop(load_config("paper_literal", ["planner.k_aux=0"]), seed=0)
    assert not literal.success


def test_the_checks_find_a_broken_readme():
    text = _text()
    long = text + "\n" * MAX_LINES
    assert any("lines, over" in p for p in structure_problems(long))
    assert any("## Safety" in p for p in structure_problems(text.replace("## Safety", "## Careful")))
    two = "```sh\n" + "\n".join(_blocks(_sections(text)["Quick start"], "sh")[0].splitlines()) + "\n"
    assert quick_start_problems(text.replace(two, two + "twdrone sim --realtime\n"))
    assert quick_start_problems(text.replace("-m pytest\n```", "-m pytest -x\n```", 1))
    assert any("twdrone fly" in p for p in commands_problems(
        text.replace("## Commands\n", "## Commands\n\n- `twdrone fly`: does not exist.\n")))
    assert any("--turbo" in p for p in commands_problems(
        text.replace("(`--threads`, `--precision`", "(`--turbo`, `--precision`")))
    assert any("1.57" in p for p in results_problems(text.replace("1.47 ms", "1.57 ms")))
    # a figure that no result holds (74/80 came to be one: a library table's expectations met)
    held = (REPO / "docs" / "results.md").read_text()
    wrong = next(f"{n}/80" for n in range(79, 0, -1) if f"{n}/80" not in held)
    assert any(wrong in p for p in results_problems(text.replace("80/80 reached", f"{wrong} reached")))
    assert any("not three" in p for p in results_problems(text.replace("\n- A plan of K", "\nA plan of K")))
    assert any("pyulog" in p for p in dependency_problems(text.replace("| pyulog |", "| ulog |")))
