"""Every module imports alone, and no two modules import each other, not even lazily.

A module that only works after another was imported first, or a pair that imports each other
inside functions (`cli` <-> `sitl/__main__` and `loop` <-> `session` did), breaks as soon as
someone imports them in another order. Two checks: each module imported alone in a fresh
interpreter, and the graph of every import statement in the project's sources (also the ones
inside functions) is acyclic.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# source folder -> package name as installed (pyproject.toml maps sitl/ to twdrone_mav.sitl)
PACKAGES = {REPO / "twdrone_mav": "twdrone_mav", REPO / "sitl": "twdrone_mav.sitl"}


def project_modules() -> dict[str, Path]:
    out = {}
    for folder, package in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            out[".".join((package, *parts))] = path
    return out


def imports_of(name: str, path: Path, modules) -> set[str]:
    """The project modules that `name`'s source imports anywhere (module level or in functions)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                root = ".".join(parts[:len(parts) - node.level + 1])
                base = f"{root}.{base}" if base else root
            # `from pkg import mod` imports the submodule mod; `from mod import name` imports mod
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state = {}  # name -> "open" while on the DFS stack, "done" after

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt, stack)):
                return cycle
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node, [])):
            return cycle
    return None


def test_the_import_graph_has_no_cycle():
    modules = project_modules()
    assert {"twdrone_mav.cli", "twdrone_mav.control.loop", "twdrone_mav.control.session",
            "twdrone_mav.sitl.__main__"} <= set(modules)
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_find_cycle_finds_a_lazy_one():
    """The checker itself, on a graph with the old loop <-> session circle."""
    assert find_cycle({"loop": {"session"}, "session": {"loop", "log"}, "log": set()}) in (
        ["loop", "session", "loop"], ["session", "loop", "session"])
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_every_module_imports_alone_in_a_fresh_interpreter(tmp_path):
    names, failed = list(project_modules()), {}
    for i in range(0, len(names), 8):  # eight interpreters at a time
        procs = {name: subprocess.Popen([sys.executable, "-c", f"import {name}"], cwd=tmp_path,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for name in names[i:i + 8]}
        for name, proc in procs.items():
            out, _ = proc.communicate(timeout=300)
            if proc.returncode != 0:
                failed[name] = out.strip().splitlines()[-1:]
    assert not failed, f"modules that do not import alone: {failed}"


# The packages as layers: each imports only the layers before it in this list (errors, settings and
# the package's __init__ are below every layer). The SITL may use the model, the shared MAVLink
# encodings, the signing key file and the settings, never the planner or the companion's loop.
LAYERS = ("model", "planner", "link", "evidence", "control", "tools", "cli")
# the core config: settings.py and the modules its sections and loader live in
SETTINGS = {"twdrone_mav.settings", "twdrone_mav.settings_loader", "twdrone_mav.settings_planner",
            "twdrone_mav.settings_scenario", "twdrone_mav.settings_sensing"}
BASE = {"twdrone_mav", "twdrone_mav.errors", "twdrone_mav.messages"} | SETTINGS
SITL_MAY_USE = ("twdrone_mav.model", "twdrone_mav.link.encoding", "twdrone_mav.link.signing", "twdrone_mav.errors", "twdrone_mav.messages",
                "twdrone_mav.settings", "twdrone_mav.settings_loader", "twdrone_mav.sitl")
# settings validates planner.temperature_rule against the rules the planner implements and
# checks the scenario's start and goal against the inflated obstacles: the imports of the core
# config above the base. Not the SITL: its sections register themselves (settings.py's docstring).
SETTINGS_MAY_USE = ("twdrone_mav.planner.temperature",
                    "twdrone_mav.model.obstacles",   # a scenario's start and goal outside them
                    "twdrone_mav.model.fence",       # ... and inside the fence (a valid polygon)
                    "twdrone_mav.model.maps",        # a map obstacle turned into boxes on load
                    "twdrone_mav.model.occupancy_settings")   # [sensing.map]'s keys


def layer_of(name: str) -> int | None:
    parts = name.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def layering_violations(graph) -> list[str]:
    bad = []
    for name, targets in graph.items():
        for t in sorted(targets):
            if name.startswith("twdrone_mav.sitl"):
                ok = t.startswith(SITL_MAY_USE)
            elif name in BASE:
                ok = t in BASE or (name in SETTINGS and t.startswith(SETTINGS_MAY_USE))
            elif t in BASE:
                ok = True
            elif t.startswith("twdrone_mav.sitl"):
                ok = layer_of(name) is not None and layer_of(name) >= LAYERS.index("tools")
            else:
                ok = layer_of(t) is not None and layer_of(t) <= layer_of(name)
            if not ok:
                bad.append(f"{name} -> {t}")
    return bad


def test_packages_import_only_the_layers_below():
    modules = project_modules()
    graph = {name: imports_of(name, path, modules) for name, path in modules.items()}
    assert layering_violations(graph) == []


def test_layering_check_finds_an_upward_import():
    assert layering_violations({"twdrone_mav.link.gcs": {"twdrone_mav.control.goals"}}) == [
        "twdrone_mav.link.gcs -> twdrone_mav.control.goals"]
    assert layering_violations({"twdrone_mav.sitl.vehicle": {"twdrone_mav.planner.kernels"}})
    assert layering_violations({"twdrone_mav.control.loop": {"twdrone_mav.evidence.record"}}) == []
    assert layering_violations({"twdrone_mav.settings": {"twdrone_mav.sitl.settings"}}) == [
        "twdrone_mav.settings -> twdrone_mav.sitl.settings"]


def sitl_imports(path: Path) -> list[str]:
    """The import statements in path (anywhere in it, `if TYPE_CHECKING:` included) that name the
    SITL: `sitl`, `twdrone_mav.sitl` or, relative to the package, `.sitl`."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            names = [base] + [f"{base.rstrip('.')}.{a.name}" if base.rstrip(".") else a.name
                              for a in node.names]
        else:
            continue
        if any(n.lstrip(".").split(".")[0] == "sitl" or n.startswith("twdrone_mav.sitl")
               for n in names):
            found.append(f"{path.name}:{node.lineno}")
    return found


def test_the_core_config_imports_nothing_from_the_sitl():
    """settings.py (and the modules it is made of) import no sitl module, also not lazily: the
    SITL's sections register themselves into settings (settings.register_section)."""
    modules = project_modules()
    assert sorted(s for name in sorted(SETTINGS) for s in sitl_imports(modules[name])) == []


def test_the_sitl_import_check_sees_every_spelling(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom .sitl.settings import X\nfrom . import sitl\n"
                   "import twdrone_mav.sitl.server\nfrom twdrone_mav.sitl import settings\n"
                   "def f():\n    from sitl.faults import Faults\n")
    assert sitl_imports(bad) == ["bad.py:2", "bad.py:3", "bad.py:4", "bad.py:5", "bad.py:7"]
    (tmp_path / "good.py").write_text("from .settings_loader import build\nimport sitlike\n")
    assert sitl_imports(tmp_path / "good.py") == []
