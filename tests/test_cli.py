"""The `twdrone` command line (cli.py): a help written for a user, the commands and their flags as
they were (`run` now has sim's --seed and --no-plots), and the logging it sets up: the library's
messages (`logging.getLogger(__name__)` under `twdrone_mav`) print bare on stderr, as the prints
they replaced did, once the CLI runs, and only warnings reach a library user who configured
nothing."""
from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys

import pytest

from twdrone_mav import __version__, cli
from twdrone_mav.cli import build_parser, log_to_stderr, main

from helpers.childenv import untraced_env

# every command and its flags before issue 33; `run` gained --seed and --no-plots (as sim's)
FLAGS = {
    "bench": ["--json", "--precision", "--quick", "--repeats", "--sensing", "--threads"],
    "check": ["--config", "--connect", "--set", "--window"],
    "courses": ["--n", "--out", "--seed"],
    "goal": ["--component-id", "--connect", "--source-system", "--system-id", "--timeout",
             "x", "y", "z"],
    "identify": ["--config", "--json", "--set", "log"],
    "plot": ["--config", "--out", "--set", "log"],
    "replay": ["--check", "--repair", "log"],
    "run": ["--config", "--connect", "--duration", "--live", "--no-plots", "--out", "--quiet",
            "--seed", "--set", "--wait-vehicle"],
    "service": ["service_command"],
    "sim": ["--config", "--live", "--no-plots", "--out", "--quiet", "--realtime", "--seed",
            "--set"],
    "sitl": ["--config", "--listen", "--lockstep", "--nice", "--parent", "--set", "--truth"],
    "sweep": ["--config", "--mavlink", "--out", "--realtime", "--scenarios", "--scheduler",
              "--seeds", "--set", "--variant", "--workers"],
}


def commands(parser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.fixture
def library_logger():
    """The `twdrone_mav` logger as it was before the test (the CLI's handler is per process)."""
    logger = logging.getLogger(cli.LIBRARY_LOGGER)
    handlers, level = list(logger.handlers), logger.level
    logger.handlers = [h for h in handlers if not isinstance(h, cli._CurrentStderr)]
    logger.setLevel(logging.NOTSET)
    yield logger
    logger.handlers, logger.level = handlers, level


# -- help -----------------------------------------------------------------------------------------

def test_help_says_what_the_tool_is_and_lists_each_command_on_one_line(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    text = build_parser().format_help()
    assert text.startswith("usage: twdrone [-h] [--version] COMMAND ...")
    assert "twdrone flies a two-wheeled drone" in text and "MAVLink" in text
    assert "twdrone COMMAND --help" in text and "twdrone sim" in text   # where to go next
    # not the developer's docstring, nor argparse's {sim,sitl,...} line
    assert "docs/design.md section 4" not in text and "Each subcommand lives" not in text
    assert "{" not in text
    lines = text.splitlines()
    assert max(map(len, lines)) <= 80
    first = lines.index("commands:") + 1
    listed = lines[first:lines.index("", first)]
    names = list(commands(build_parser()))
    assert len(listed) == len(names)                        # one line each, nothing wrapped
    for name, line in zip(names, listed):
        assert line.split()[0] == name and len(line.split(None, 1)[1]) > 20, line


def test_each_command_s_help_starts_with_what_it_does(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["run", "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert "Fly a vehicle: the controller against any MAVLink autopilot." in out
    assert "--seed SEED" in out and "--no-plots" in out


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"twdrone {__version__}"


# -- the commands and their flags -----------------------------------------------------------------

def test_the_commands_and_their_flags_are_kept():
    got = {name: sorted(s for a in p._actions if not isinstance(a, argparse._HelpAction)
                        for s in (a.option_strings or [a.dest]))
           for name, p in commands(build_parser()).items()}
    assert got == FLAGS


@pytest.mark.parametrize("command", [["sim"], ["run", "--connect", "udpin:127.0.0.1:14540"]])
def test_run_takes_seed_and_no_plots_as_sim_does(command):
    from twdrone_mav.control.session import load_run_config
    parser = build_parser()
    args = parser.parse_args(command)
    assert args.seed is None and args.no_plots is False and args.quiet is False and args.out is None
    args = parser.parse_args([*command, "--seed", "7", "--no-plots", "--out", "runs/x"])
    assert args.seed == 7 and args.no_plots is True
    assert load_run_config(args).planner.seed == 7   # the seed reaches the planner's config
    cli.resolve_paths(args)
    assert args.out == os.path.join(os.getcwd(), "runs", "x")   # absolute before the command


# -- logging --------------------------------------------------------------------------------------

def test_the_cli_prints_the_library_s_messages_bare_before_any_command(monkeypatch, capsys,
                                                                        library_logger):
    import twdrone_mav.tools.bench as bench

    def fake_bench(args):
        logging.getLogger("twdrone_mav.control.fence").info("twdrone: fence in force: x")
        logging.getLogger("twdrone_mav.sitl.server").warning("sitl: a warning")
        logging.getLogger("twdrone_mav.sitl.faults").debug("not shown")
        logging.getLogger("elsewhere").info("not ours")
        return 0
    monkeypatch.setattr(bench, "main_bench", fake_bench)
    assert main(["bench"]) == 0
    assert main(["bench"]) == 0      # a second run in the same process: still one handler
    assert capsys.readouterr().err == "twdrone: fence in force: x\nsitl: a warning\n" * 2
    assert sum(isinstance(h, cli._CurrentStderr) for h in library_logger.handlers) == 1


def test_the_handler_writes_to_the_stderr_of_the_moment(capsys, library_logger):
    handler = log_to_stderr()
    assert log_to_stderr() is handler
    log = logging.getLogger("twdrone_mav.planner.guide")
    log.info("first")
    assert capsys.readouterr().err == "first\n"
    log_to_stderr(logging.WARNING)   # the level can be raised (a quieter CLI)
    log.info("hidden")
    log.warning("shown")
    assert capsys.readouterr().err == "shown\n"


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=untraced_env())


def test_a_library_user_sees_only_warnings_unless_they_configure_logging():
    proc = run_python("from twdrone_mav.control import fence\n"
                      "fence.log.info('twdrone: fence in force: x')\n"
                      "fence.log.warning('twdrone: a warning')\n")
    assert proc.returncode == 0 and proc.stderr == "twdrone: a warning\n", proc.stderr
    assert proc.stdout == ""


def test_a_cli_process_prints_the_messages_on_its_stderr():
    """A fresh interpreter whose stderr is a pipe (as `python -m twdrone_mav.cli` in a child)."""
    proc = run_python("import logging, sys\n"
                      "import twdrone_mav.tools.bench as bench\n"
                      "from twdrone_mav.cli import main\n"
                      "def fake(args):\n"
                      "    logging.getLogger('twdrone_mav.sitl.faults').info('sitl: fault x')\n"
                      "    return 0\n"
                      "bench.main_bench = fake\n"
                      "sys.exit(main(['bench']))\n")
    assert proc.returncode == 0 and proc.stderr == "sitl: fault x\n", proc.stderr


# -- bad output paths: one line naming the path and the fix, exit 1, before any work (issue 31) --
@pytest.mark.parametrize("command", [
    ["sim", "--no-plots"], ["run", "--connect", "udpin:127.0.0.1:0"], ["plot", "LOG"],
    ["courses", "--seed", "1", "--n", "1"], ["sweep", "--seeds", "0"]])
def test_an_output_folder_that_is_a_file_is_one_line(tmp_path, capsys, command):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    argv = [str(tmp_path / "missing.mcap") if c == "LOG" else c for c in command]
    assert main([*argv, "--out", str(a_file)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"PathError: --out {a_file} is a file, not a folder: name a folder (it is made if missing)"
    assert "Traceback" not in err and a_file.read_text() == "x"


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    bad = tmp_path / "f" / "sub" / "out"     # below a file: no folder can be made there
    assert main(["sim", "--out", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"PathError: --out {bad}: cannot make ") and "name another path" in err
    assert main(["sim", "--out", "/proc/twdrone/out"]) == 1   # a file system that takes none
    assert "cannot make /proc/twdrone" in capsys.readouterr().err


def test_repair_and_truth_must_name_files(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "log.mcap"), "--repair", str(tmp_path)]) == 1
    assert capsys.readouterr().err.strip() == f"PathError: --repair {tmp_path} is a folder: name a file in it"
    assert main(["sitl", "--truth", str(tmp_path)]) == 1
    assert "PathError: --truth" in capsys.readouterr().err


def test_a_negative_courses_seed_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["courses", "--seed", "-5", "--out", "/tmp/unused"])
    assert exit_.value.code == 2
    assert "argument --seed: -5 is negative: the seed must be 0 or more" in capsys.readouterr().err
