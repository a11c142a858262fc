"""Where, when and on what a benchmark's rows were written, recorded as they are written.

    provenance(config=None, overrides=(), repo=None) -> dict

    {"schema": 1,
     "commit": "<git rev-parse HEAD>", "dirty": false,            # dirty_paths: when dirty
     "date": "2026-12-18T02:17:30Z",                               # UTC, at this call
     "machine": {"cpu": "AMD EPYC", "llvm_cpu": "znver4", "cores": 2, "cores_usable": 2,
                 "host": "...", "os": "Linux-...", "python": "3.11.7", "numpy": "...",
                 "numba": "0.68.1", "bench_threads1_ms": 3.35, "bench": {...}},
     "config_sha256": "<sha256>", "config": "defaults" | "<path>", "overrides": [...]}

commit, dirty: the checkout's HEAD and whether it differs from it: `git status --porcelain`
lists a change, staged or not, to a tracked file, or an untracked file git does not ignore.
Anything under benchmarks/results/ is left out of that: those are the rows being written (a
resumed run, or a run that rewrites a committed result, would otherwise call its own output a
dirty tree), never code a row depends on. dirty_paths names what differs (the first 20, and
dirty_count). Read afresh at every call; a HEAD that moved since this process's first call also
gives commit_at_start (a run that spans a commit says so).

machine: the CPU (/proc/cpuinfo's model name, else platform), the CPU LLVM compiles for
(numba's kernels, and with them the command digests, depend on it), os.cpu_count() and the
cores this process may use, the Python, NumPy and numba versions, and bench_threads1_ms: the
K = 1500, T = 100 planning step of `twdrone bench --threads 1`, p50 over 30 steps timed alone in
a fresh process (BENCH_SNIPPET, as benchmarks/loop_profile.py states its settings), about a
second once numba's cache is warm. Taken once per process, at the first call (call provenance()
before loading the machine, as loop_profile.py does), and kept. TWDRONE_PROVENANCE_BENCH=0 skips
it (tests): bench_threads1_ms is then null and bench says why.

config_sha256: sha256 of the resolved config's Config.to_dict() as JSON with sorted keys
(config_digest): config is None (the bundled default, paper.toml), a path or bundled name (loaded
with the overrides), a folder (every *.toml in it: configs maps each file to its digest and the
digest is that map's), a Config, or a plain dict. Rows measured in another checkout (repo given,
not this one: planner_cost.py and kernel_asm.py --base) carry no config digest: this checkout's
settings cannot load that one's config.

The convention, for every script in benchmarks/ that writes rows:

1. Every row carries its own "provenance" key, filled in when the row is written (stamp()). A row
   is a line of a .jsonl file, an element of a JSON file's top-level list, an element of the
   "rows" (or else "runs") list of a JSON file's top-level object, or else that object itself
   (records() says which). A row per row, not a header per file: rows of a resumed run, or rows
   concatenated from several folders (docs/results.md's tables), keep theirs.
2. Rows another program writes (`twdrone sweep`'s OUT/results.jsonl) are not rewritten: the
   script that runs it appends one record per run to OUT/provenance.json before it starts
   (append_run, or from a shell script `python benchmarks/provenance.py --out OUT/provenance.json
   -- SWEEP ARGUMENTS`): {"provenance": ..., "command": ..., "rows": "results.jsonl",
   "rows_before": N}, N the rows already in the file, so that the rows after the N-th are that
   run's (twdrone sweep appends and resumes).
3. A command's JSON printed to a file by hand (`twdrone bench --json > FILE`) is stamped after:
   `twdrone bench --json | python benchmarks/provenance.py --stamp - > FILE`.

benchmarks/render_results.py reads rows' provenance where present (docs/results.md names the
commit, date and machine each table's rows were written with) and benchmarks/results/
PROVENANCE.json for rows older than this module, whose provenance was typed in afterwards.

    python benchmarks/provenance.py [--config PATH ...] [--set KEY=VALUE ...]   # print it
    python benchmarks/provenance.py --out DIR/provenance.json [--rows FILE] -- [twdrone sweep args]
    python benchmarks/provenance.py --stamp FILE|- [--config PATH] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
IGNORED = "benchmarks/results/"     # outputs, not code: not part of the dirty flag
DIRTY_LISTED = 20
BENCH_ENV = "TWDRONE_PROVENANCE_BENCH"
BENCH_SNIPPET = ("from twdrone_mav.tools.bench import time_grid; import json; "
                 "print(json.dumps(time_grid([(1500, 100)], 30, threads=1)[0]))")
BENCH_TIMEOUT_S = 600   # a cold numba cache compiles the planner first

_machine: dict | None = None
_head_at_start: dict[str, str | None] = {}


# ----------------------------------------------------------------------------- git
def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True,
                          timeout=60).stdout


def dirty_paths(porcelain_z: str) -> list[str]:
    """The paths of `git status --porcelain -z` output, less those under IGNORED."""
    paths, items = [], porcelain_z.split("\0")
    i = 0
    while i < len(items):
        item = items[i]
        i += 1
        if len(item) < 4:
            continue
        status, path = item[:2], item[3:]
        if "R" in status or "C" in status:
            i += 1   # a rename's or copy's source path follows
        if not path.startswith(IGNORED):
            paths.append(path)
    return sorted(paths)


def git_state(repo: str | Path | None = None) -> dict:
    """commit, dirty (and dirty_paths, dirty_count), commit_at_start where HEAD has moved."""
    repo = Path(repo) if repo else REPO
    try:
        commit = _git(repo, "rev-parse", "HEAD").strip()
        paths = dirty_paths(_git(repo, "status", "--porcelain", "-z", "--untracked-files=normal"))
    except (OSError, subprocess.SubprocessError) as e:
        return {"commit": None, "dirty": None, "git_error": f"not a git checkout? {e}"[:200]}
    out: dict = {"commit": commit, "dirty": bool(paths)}
    if paths:
        out["dirty_paths"] = paths[:DIRTY_LISTED]
        out["dirty_count"] = len(paths)
    start = _head_at_start.setdefault(str(repo.resolve()), commit)
    if start != commit:
        out["commit_at_start"] = start
    return out


# ----------------------------------------------------------------------------- machine
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "Processor", "cpu model") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def _llvm_cpu() -> str | None:
    try:
        import llvmlite.binding as llvm
        return llvm.get_host_cpu_name()
    except Exception:   # noqa: BLE001 - no llvmlite, or one that cannot say: not recorded
        return None


def bench_figure(timeout: float = BENCH_TIMEOUT_S) -> dict:
    """`twdrone bench --threads 1`'s K 1500 T 100 row, timed in a fresh process (its p50_ms), or
    {"skipped": why} / {"error": what}."""
    if os.environ.get(BENCH_ENV, "1").strip().lower() in ("0", "off", "no", "false", "skip"):
        return {"skipped": f"{BENCH_ENV}={os.environ[BENCH_ENV]}"}
    try:
        out = subprocess.run([sys.executable, "-c", BENCH_SNIPPET], cwd=REPO, capture_output=True,
                             text=True, check=True, timeout=timeout).stdout
        row = json.loads(out.strip().splitlines()[-1])
    except (OSError, subprocess.SubprocessError, ValueError, IndexError) as e:
        return {"error": str(e)[:300]}
    return {k: row[k] for k in ("K", "T", "threads", "precision", "repeats", "min_ms", "p50_ms",
                                "p99_ms") if k in row}


def machine() -> dict:
    """This machine (cached for the process; the bench figure at the first call)."""
    global _machine
    if _machine is None:
        try:
            usable = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            usable = os.cpu_count()
        bench = bench_figure()
        _machine = {"cpu": cpu_model(), "llvm_cpu": _llvm_cpu(), "cores": os.cpu_count(),
                    "cores_usable": usable, "host": platform.node(), "os": platform.platform(),
                    "python": platform.python_version(), "numpy": _version("numpy"),
                    "numba": _version("numba"), "bench_threads1_ms": bench.get("p50_ms"),
                    "bench": bench}
    return dict(_machine)


# ----------------------------------------------------------------------------- config
def _plain(o):
    return o.tolist() if hasattr(o, "tolist") else str(o)


def digest(data) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=_plain)
    return hashlib.sha256(text.encode()).hexdigest()


def config_digest(config=None, overrides=()) -> dict:
    """{"config_sha256", "config", "overrides"[, "configs"]} of a config (see the module's doc);
    a config that does not load gives config_error and no digest."""
    overrides = [str(o) for o in overrides]
    if isinstance(config, (list, tuple)):   # several: each one's digest, and the digest of those
        each = {str(c): config_digest(c, overrides) for c in config}
        configs = {name: d["config_sha256"] for name, d in each.items()}
        return {"config_sha256": digest(configs), "config": list(configs), "overrides": overrides,
                "configs": configs}
    out: dict = {"config": "defaults" if config is None else "given", "overrides": overrides}
    try:
        if hasattr(config, "to_dict"):
            data = config.to_dict()
        elif isinstance(config, dict):
            data = config
        else:
            from twdrone_mav.settings import load_config
            if config is not None and Path(config).is_dir():
                files = sorted(Path(config).glob("*.toml"))
                out["config"] = str(config)
                out["configs"] = {f.name: digest(load_config(str(f), overrides).to_dict()) for f in files}
                return {"config_sha256": digest(out["configs"]), **out}
            if config is not None:
                out["config"] = str(config)
            data = load_config(None if config is None else str(config), overrides).to_dict()
    except Exception as e:   # noqa: BLE001 - a row is still written, saying why it has no digest
        return {"config_sha256": None, **out, "config_error": f"{type(e).__name__}: {e}"[:300]}
    return {"config_sha256": digest(data), **out}


# ----------------------------------------------------------------------------- provenance
def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def provenance(config=None, overrides=(), repo=None) -> dict:
    """The commit (dirty flag), UTC date-time, machine and config digest of a row written now."""
    other = repo is not None and Path(repo).resolve() != REPO
    p = {"schema": SCHEMA, **git_state(repo), "date": utc_now(), "machine": machine()}
    if other:
        p["checkout"] = str(repo)
        p.update({"config_sha256": None, "config": "not hashed: another checkout's config"})
    else:
        p.update(config_digest(config, overrides))
    return p


def stamp(row: dict, config=None, overrides=(), repo=None, given: dict | None = None) -> dict:
    """The row with its provenance (given, or taken now); a row that has one keeps it."""
    if "provenance" in row:
        return row
    return {**row, "provenance": given if given is not None else provenance(config, overrides, repo)}


def _row_list(value) -> bool:
    return isinstance(value, list) and all(isinstance(r, dict) for r in value)


def records(doc) -> list:
    """The rows of a JSON document that carry a provenance each (the module's convention)."""
    if isinstance(doc, list):
        return doc
    if isinstance(doc, dict):
        for key in ("rows", "runs"):
            if _row_list(doc.get(key)):
                return doc[key]
    return [doc]


def stamp_doc(doc, config=None, overrides=(), given: dict | None = None):
    """A JSON document with a provenance on each of its rows (records()) that lacks one: one
    provenance, taken now (or given), for all of them."""
    given = given if given is not None else provenance(config, overrides)
    if isinstance(doc, list):
        return [stamp(r, given=given) if isinstance(r, dict) else r for r in doc]
    if not isinstance(doc, dict):
        return doc
    for key in ("rows", "runs"):
        if _row_list(doc.get(key)):
            return {**doc, key: [stamp(r, given=given) for r in doc[key]]}
    return stamp(doc, given=given)


def read_rows(path: str | Path) -> list:
    """The rows of a .json or .jsonl file (records())."""
    text = Path(path).read_text()
    if str(path).endswith(".jsonl"):
        return [json.loads(line) for line in text.splitlines() if line.strip()]
    return records(json.loads(text))


def describe_machine(m: dict) -> str:
    """A machine record in a few words: CPU (the CPU LLVM compiles for), cores."""
    m = m or {}
    cpu = m.get("cpu") or "?"
    return cpu + (f" ({m['llvm_cpu']})" if m.get("llvm_cpu") else "") + f", {m.get('cores', '?')} cores"


def describe(p: dict) -> str:
    """One line: commit (dirty), date, machine, bench."""
    if not p:
        return "no provenance"
    m = p.get("machine") or {}
    commit = (p.get("commit") or "no commit")[:7] + (" (dirty)" if p.get("dirty") else "")
    bench = f", bench {m['bench_threads1_ms']:.2f} ms" if m.get("bench_threads1_ms") else ""
    return f"{commit}, {p.get('date', '?')}, {describe_machine(m)}{bench}"


def append_run(path: str | Path, command: str | None = None, rows: str | Path | None = None,
               config=None, overrides=(), given: dict | None = None) -> dict:
    """Append this run's record to a provenance.json beside rows another program writes."""
    path = Path(path)
    rows_path = Path(rows) if rows else path.parent / "results.jsonl"
    before = (sum(1 for line in rows_path.read_text().splitlines() if line.strip())
              if rows_path.exists() else 0)
    doc = json.loads(path.read_text()) if path.exists() else {
        "about": "One record per run that wrote rows into this folder, taken as it started: the "
                 "rows of `rows` after the first rows_before are that run's "
                 "(benchmarks/provenance.py).", "runs": []}
    run = {"provenance": given if given is not None else provenance(config, overrides),
           "command": command, "rows": rows_path.name, "rows_before": before}
    doc["runs"].append(run)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return run


def sweep_config(args: list[str]) -> tuple[list, list]:
    """(configs, overrides) of `twdrone sweep` arguments: --config / --scenarios, --set."""
    configs, overrides = [], []
    it = iter(args)
    for a in it:
        key, eq, value = a.partition("=")
        if key in ("--config", "--scenarios", "--set"):
            value = value if eq else next(it, "")
            (overrides if key == "--set" else configs).append(value)
    return configs, overrides


def _stamp_file(src: str, given: dict) -> None:
    text = sys.stdin.read() if src == "-" else Path(src).read_text()
    try:
        doc, lines = json.loads(text), False
    except ValueError:
        doc, lines = [json.loads(line) for line in text.splitlines() if line.strip()], True
    doc = stamp_doc(doc, given=given)
    out = ("".join(json.dumps(r) + "\n" for r in doc) if lines else json.dumps(doc, indent=1) + "\n")
    if src == "-":
        sys.stdout.write(out)
    else:
        Path(src).write_text(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", action="append", default=[], help="a config file, name or folder")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None, help="append a run record to this provenance.json")
    ap.add_argument("--rows", default=None, help="with --out: the rows file (default results.jsonl)")
    ap.add_argument("--stamp", default=None, metavar="FILE",
                    help="add provenance to the rows of FILE lacking one (-: stdin to stdout)")
    ap.add_argument("sweep_args", nargs=argparse.REMAINDER,
                    help="after --: the twdrone sweep arguments (--config/--scenarios/--set read)")
    args = ap.parse_args(argv)
    rest = args.sweep_args[1:] if args.sweep_args[:1] == ["--"] else args.sweep_args
    configs, sets = sweep_config(rest)
    configs, sets = [*args.config, *configs], [*args.sets, *sets]
    given = provenance(None if not configs else configs[0] if len(configs) == 1 else configs, sets)
    if args.stamp:
        _stamp_file(args.stamp, given)
    elif args.out:
        command = " ".join(["twdrone sweep", *rest]) if rest else None
        run = append_run(args.out, command, args.rows, given=given)
        print(f"provenance: {describe(run['provenance'])} -> {args.out}", file=sys.stderr)
    else:
        print(json.dumps(given, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
