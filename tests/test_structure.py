"""The house kept (issue 33): no module grows past MAX_LINES but the numba kernels, and the core
config does not depend on the simulator (the layering itself: tests/test_imports.py)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 400
KERNELS = {"twdrone_mav/planner/kernels.py"}   # numba kernels: split by job only where it reads better


def _modules():
    for package in ("twdrone_mav", "sitl"):
        yield from sorted((ROOT / package).rglob("*.py"))


def long_modules(paths, root) -> dict:
    return {str(p.relative_to(root)): n for p in paths
            if (n := len(p.read_text().splitlines())) > MAX_LINES}


def sitl_imports(source: str) -> list:
    tree = ast.parse(source)
    named = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    named += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    return [m for m in named if "sitl" in m.split(".")]


def test_no_module_is_over_400_lines_but_the_kernels():
    long = long_modules(_modules(), ROOT)
    assert set(long) <= KERNELS, {k: v for k, v in long.items() if k not in KERNELS}


def test_the_core_config_imports_nothing_of_the_sitl():
    assert sitl_imports((ROOT / "twdrone_mav" / "settings.py").read_text()) == []


def test_the_checks_can_fail(tmp_path):
    (tmp_path / "long.py").write_text("x = 1\n" * (MAX_LINES + 1))
    (tmp_path / "short.py").write_text("x = 1\n" * MAX_LINES)
    assert long_modules(sorted(tmp_path.glob("*.py")), tmp_path) == {"long.py": MAX_LINES + 1}
    assert sitl_imports("from .sitl.settings import X\nimport twdrone_mav.sitl\nimport os") == \
        ["sitl.settings", "twdrone_mav.sitl"]


def test_one_control_cycle_serves_the_loop_the_harness_and_replay():
    """The sequence estimate -> predict -> plan -> send is written once (control/cycle.py)."""
    for path in ("twdrone_mav/control/loop.py", "twdrone_mav/tools/harness.py",
                 "twdrone_mav/tools/replay.py"):
        text = (ROOT / path).read_text()
        assert "ControlCycle" in text and "sent_input(" not in text and "predict_through(" not in text, path
