"""benchmarks/provenance.py: a row's provenance (commit and a dirty flag that is right, date,
machine, config digest), the convention every benchmark script follows when it writes rows, and
benchmarks/results/PROVENANCE.json's commits against git."""
from __future__ import annotations

import datetime
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BENCHMARKS = REPO / "benchmarks"
RESULTS = BENCHMARKS / "results"
sys.path.insert(0, str(BENCHMARKS))
import provenance as prov  # noqa: E402

MACHINE_KEYS = {"cpu", "llvm_cpu", "cores", "cores_usable", "host", "os", "python", "numpy", "numba",
                "bench_threads1_ms", "bench"}


@pytest.fixture(autouse=True)
def no_bench(monkeypatch):
    """No bench figure (a second of planning) in these tests, and a fresh machine cache."""
    monkeypatch.setenv(prov.BENCH_ENV, "0")
    monkeypatch.setattr(prov, "_machine", None)


def git(repo, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.com", *args], cwd=repo,
                          check=True, capture_output=True, text=True).stdout.strip()


# ----------------------------------------------------------------------------- provenance()
def test_provenance_has_every_field():
    p = prov.provenance()
    assert p["schema"] == prov.SCHEMA
    assert re.fullmatch(r"[0-9a-f]{40}", p["commit"]) and p["commit"] == git(REPO, "rev-parse", "HEAD")
    assert isinstance(p["dirty"], bool)
    assert p["dirty"] == bool(p.get("dirty_paths"))
    when = datetime.datetime.strptime(p["date"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.timezone.utc)
    assert abs((datetime.datetime.now(datetime.timezone.utc) - when).total_seconds()) < 120
    m = p["machine"]
    assert set(m) == MACHINE_KEYS
    assert m["cores"] == os.cpu_count() and m["cores_usable"] >= 1 and m["cpu"]
    assert m["python"].count(".") == 2 and m["numba"] and m["numpy"]
    assert m["bench_threads1_ms"] is None and "skipped" in m["bench"]   # TWDRONE_PROVENANCE_BENCH=0
    assert re.fullmatch(r"[0-9a-f]{64}", p["config_sha256"])
    assert p["config"] == "defaults" and p["overrides"] == []


def test_the_bench_figure_is_taken_once_per_process(monkeypatch):
    calls = []
    monkeypatch.setattr(prov, "bench_figure", lambda: calls.append(1) or {"p50_ms": 3.5, "K": 1500})
    a, b = prov.provenance(), prov.provenance()
    assert calls == [1]
    assert a["machine"]["bench_threads1_ms"] == b["machine"]["bench_threads1_ms"] == 3.5
    assert "3.50 ms" in prov.describe(a)


def test_a_bench_figure_that_fails_is_recorded_not_raised(monkeypatch):
    monkeypatch.setenv(prov.BENCH_ENV, "1")
    monkeypatch.setattr(prov, "BENCH_SNIPPET", "raise SystemExit(3)")
    assert "error" in prov.bench_figure()


def test_the_config_digest_is_of_the_resolved_config():
    from twdrone_mav.settings import load_config
    cfg = load_config(None)
    same = prov.config_digest(None, [f"planner.K={cfg.planner.K}"])["config_sha256"]
    assert prov.config_digest()["config_sha256"] == same == prov.config_digest(cfg)["config_sha256"]
    assert prov.config_digest(cfg.to_dict())["config_sha256"] == same
    assert prov.config_digest(None, ["planner.K=500"])["config_sha256"] != same
    paper = REPO / "config" / "scenarios" / "paper.toml"
    assert prov.config_digest(str(paper))["config_sha256"] == prov.digest(load_config(str(paper)).to_dict())
    folder = prov.config_digest(str(REPO / "config" / "scenarios"))
    assert set(folder["configs"]) == {f.name for f in (REPO / "config" / "scenarios").glob("*.toml")}
    assert folder["config_sha256"] == prov.digest(folder["configs"])
    bad = prov.config_digest(None, ["planner.no_such_key=1"])
    assert bad["config_sha256"] is None and "config_error" in bad
    assert prov.digest({"a": 1, "b": [1, 2]}) == prov.digest({"b": [1, 2], "a": 1})


# ----------------------------------------------------------------------------- the dirty flag
def test_the_dirty_flag_in_a_repository(tmp_path):
    repo = tmp_path / "repo"
    (repo / "benchmarks" / "results").mkdir(parents=True)
    git(repo, "init", "-q")
    (repo / "code.py").write_text("x = 1\n")
    (repo / "benchmarks" / "results" / "rows.jsonl").write_text("{}\n")
    git(repo, "add", ".")
    git(repo, "commit", "-q", "-m", "first")
    head = git(repo, "rev-parse", "HEAD")
    clean = prov.git_state(repo)
    assert clean == {"commit": head, "dirty": False}

    # the rows being written, tracked or not, are not a dirty tree
    (repo / "benchmarks" / "results" / "rows.jsonl").write_text("{}\n{}\n")
    (repo / "benchmarks" / "results" / "new_run").mkdir()
    (repo / "benchmarks" / "results" / "new_run" / "results.jsonl").write_text("{}\n")
    assert prov.git_state(repo)["dirty"] is False

    # a change to code, staged or not, and an untracked file elsewhere are
    (repo / "code.py").write_text("x = 2\n")
    state = prov.git_state(repo)
    assert state["dirty"] is True and state["dirty_paths"] == ["code.py"] and state["dirty_count"] == 1
    git(repo, "add", "code.py")
    assert prov.git_state(repo)["dirty_paths"] == ["code.py"]
    git(repo, "checkout", "-q", "HEAD", "--", "code.py")
    assert prov.git_state(repo)["dirty"] is False
    (repo / "helper.py").write_text("")
    assert prov.git_state(repo)["dirty_paths"] == ["helper.py"]
    git(repo, "mv", "code.py", "renamed.py")
    assert prov.git_state(repo)["dirty_paths"] == ["helper.py", "renamed.py"]

    # a HEAD that moved during the process says where it started
    git(repo, "commit", "-q", "-am", "second")
    moved = prov.git_state(repo)
    assert moved["commit"] != head and moved["commit_at_start"] == head

    # another checkout's rows: its commit, no digest of this checkout's config
    other = prov.provenance(repo=repo)
    assert other["commit"] == moved["commit"] and other["config_sha256"] is None
    (tmp_path / "plain").mkdir()
    assert prov.git_state(tmp_path / "plain")["commit"] is None   # not a checkout: no commit, no flag


def test_dirty_paths_parses_renames_and_skips_results():
    z = "\0".join([" M code.py", "R  new.py", "old.py", "?? benchmarks/results/x/", "?? tool.py", ""])
    assert prov.dirty_paths(z) == ["code.py", "new.py", "tool.py"]


# ----------------------------------------------------------------------------- the convention
def test_records_and_stamping_follow_the_convention():
    given = {"commit": "c" * 40, "dirty": False, "date": "2026-12-24T00:00:00Z", "machine": {}}
    listed = prov.stamp_doc([{"a": 1}, {"a": 2, "provenance": {"kept": True}}], given=given)
    assert listed[0]["provenance"] is given and listed[1]["provenance"] == {"kept": True}
    doc = prov.stamp_doc({"runs": 7, "rows": [{"a": 1}]}, given=given)   # guide_build's rows.json
    assert doc["runs"] == 7 and doc["rows"][0]["provenance"] is given and "provenance" not in doc
    runs = prov.stamp_doc({"when": "x", "runs": [{"rows": []}]}, given=given)   # bench_runs.json
    assert runs["runs"][0]["provenance"] is given
    single = prov.stamp_doc({"cycles": 400, "du0": {"p50": 0.1}}, given=given)   # precision.json
    assert single["provenance"] is given
    assert prov.records(single) == [single] and prov.records(doc) == doc["rows"]


def test_report_write_json_stamps_rows(tmp_path):
    import report
    report.write_json(tmp_path / "rows.json", [{"K": 1500}], None, ["planner.K=1500"])
    row, = json.loads((tmp_path / "rows.json").read_text())
    assert row["K"] == 1500 and row["provenance"]["overrides"] == ["planner.K=1500"]
    assert prov.read_rows(tmp_path / "rows.json") == [row]
    report.write_json(None, [{"K": 1}])   # no --json: nothing written, nothing taken


def test_a_sweep_folder_gets_a_record_per_run(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "results.jsonl").write_text('{"seed": 0}\n{"seed": 1}\n\n')
    assert prov.main(["--out", str(out / "provenance.json"), "--", "--scenarios",
                      str(REPO / "config" / "scenarios"), "--seeds", "0-1", "--set", "planner.K=500",
                      "--variant", "a:planner.k_aux=0", "--out", str(out)]) == 0
    (out / "results.jsonl").write_text('{"seed": 0}\n{"seed": 1}\n{"seed": 2}\n')
    prov.append_run(out / "provenance.json", "twdrone sweep (resumed)")
    doc = json.loads((out / "provenance.json").read_text())
    first, second = doc["runs"]
    assert first["rows"] == "results.jsonl" and first["rows_before"] == 2 and second["rows_before"] == 3
    assert first["command"].startswith("twdrone sweep --scenarios") and "--variant" in first["command"]
    p = first["provenance"]
    assert p["overrides"] == ["planner.K=500"] and "paper.toml" in p["configs"]
    assert set(p["machine"]) == MACHINE_KEYS
    assert prov.sweep_config(["--config=a.toml", "--set", "x=1", "--seeds", "0"]) == (["a.toml"], ["x=1"])


def test_stamp_mode_adds_provenance_to_a_commands_output(tmp_path, capsys, monkeypatch):
    listed = tmp_path / "bench.json"
    listed.write_text(json.dumps([{"impl": "numba"}, {"impl": "numpy"}]))
    prov.main(["--stamp", str(listed), "--set", "planner.threads=1"])
    rows = json.loads(listed.read_text())
    assert [r["provenance"]["overrides"] for r in rows] == [["planner.threads=1"]] * 2
    lines = tmp_path / "rows.jsonl"
    lines.write_text('{"a": 1}\n{"a": 2}\n')
    prov.main(["--stamp", str(lines)])
    assert all("provenance" in r for r in prov.read_rows(lines))
    monkeypatch.setattr(sys, "stdin", io.StringIO('[{"a": 1}]'))
    prov.main(["--stamp", "-"])
    assert json.loads(capsys.readouterr().out)[0]["provenance"]["commit"]


# ----------------------------------------------------------------------------- every script
WRITES = re.compile(r"json\.dump|write_json\(|\.jsonl|csv\.")
USES = re.compile(r"^\s*(from (benchmarks\.)?provenance import|import provenance)", re.M)
NOT_ROW_WRITERS = {"render_results.py": "writes docs/results.md from the rows",
                   "provenance.py": "the module itself",
                   "report.py": "write_json, which stamps rows (checked below)"}


def test_every_benchmark_script_that_writes_rows_uses_provenance():
    writers = []
    for script in sorted(BENCHMARKS.glob("*.py")):
        src = script.read_text()
        if script.name in NOT_ROW_WRITERS or not WRITES.search(src):
            continue
        writers.append(script.name)
        assert USES.search(src) or re.search(r"^from report import .*write_json", src, re.M), (
            f"benchmarks/{script.name} writes rows without benchmarks/provenance.py")
    assert USES.search((BENCHMARKS / "report.py").read_text())
    assert set(writers) >= {   # the row writers of today, so that a changed pattern misses none
        "bench_repeat.py", "disturbance.py", "encode_cost.py", "guide_build.py", "kernel_asm.py",
        "kernel_parts.py", "live_jitter.py", "log_jitter.py", "loop_profile.py", "obstacle_kinds.py",
        "planner_cost.py", "precision.py", "robustness.py"}, writers


def test_every_benchmark_shell_script_writes_its_sweeps_provenance():
    helper = (BENCHMARKS / "provenance.sh").read_text()
    body = helper[helper.index("sweep() {"):]
    assert body.index("provenance_of") < body.index("$TW sweep")
    for script in sorted(BENCHMARKS.glob("*.sh")):
        if script.name == "provenance.sh":
            continue
        src = "\n".join(line for line in script.read_text().splitlines() if not line.lstrip().startswith("#"))
        if not re.search(r"\bsweep\b", src):
            continue
        assert re.search(r"^\. benchmarks/provenance\.sh$", src, re.M), script.name
        direct = len(re.findall(r"(\$TW|twdrone_mav\.cli|twdrone) sweep\b", src))
        assert direct <= len(re.findall(r"^\s*provenance_of ", src, re.M)), (
            f"benchmarks/{script.name}: a sweep without its provenance (use sweep OUT ARGS)")


# ----------------------------------------------------------------------------- PROVENANCE.json
def _touching() -> dict[str, set[str]]:
    """Every path under benchmarks/results/ that git knows, with the commits that touched it
    (a rename's commits under its old name too, as git log --follow)."""
    out = subprocess.run(["git", "log", "-M", "--format=@%H", "--name-status", "--", "benchmarks/results"],
                         cwd=REPO, capture_output=True, text=True, check=True).stdout
    touched: dict[str, set[str]] = {}
    renames, order = [], {}
    commit = None
    for line in out.splitlines():
        if line.startswith("@"):
            commit = line[1:]
            order[commit] = len(order)   # 0: the newest
        elif line.strip():
            status, *paths = line.split("\t")
            for path in paths:
                touched.setdefault(path, set()).add(commit)
            if status.startswith("R"):
                renames.append((paths[0], paths[1], commit))
    for old, new, when in reversed(renames):   # oldest first: a chain of renames carries through
        touched[new] |= {c for c in touched.get(old, set()) if order[c] >= order[when]}
    return touched


@pytest.fixture(scope="module")
def history():
    if subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=REPO, capture_output=True,
                      text=True).stdout.strip() != "false":
        pytest.skip("no full git history here")
    return _touching()


def _commits_of(touched, name) -> set[str]:
    prefix = f"benchmarks/results/{name}"
    return {c for path, cs in touched.items() if path == prefix or path.startswith(prefix + "/") for c in cs}


def test_provenance_commits_exist_and_touched_their_files(history):
    provenance = json.loads((RESULTS / "PROVENANCE.json").read_text())
    wrong = []
    for name, entry in provenance["results"].items():
        assert entry["commit_source"].startswith("git:"), name
        checks = [(name, entry["commit"])] + [(f"{name}/{part}", p["commit"])
                                              for part, p in entry.get("parts", {}).items()]
        for path, commit in checks:
            full = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"],
                                  cwd=REPO, capture_output=True, text=True).stdout.strip()
            if not full:
                wrong.append(f"{path}: {commit} is no commit")
            elif full not in _commits_of(history, path):
                wrong.append(f"{path}: {commit} touched none of its files")
    assert not wrong, "\n".join(wrong)


def test_a_result_of_several_commits_names_each_part(history):
    provenance = json.loads((RESULTS / "PROVENANCE.json").read_text())
    for name, entry in provenance["results"].items():
        if "parts" not in entry:
            continue
        tracked = subprocess.run(["git", "ls-files", "--", f"benchmarks/results/{name}"], cwd=REPO,
                                 capture_output=True, text=True, check=True).stdout.split()
        parts = {p[len(f"benchmarks/results/{name}/"):].split("/")[0] for p in tracked}
        assert set(entry["parts"]) == parts, name


# ----------------------------------------------------------------------------- docs/results.md
def test_results_doc_names_the_rows_own_provenance(tmp_path, monkeypatch):
    import render_results as rr
    a = {"commit": "a" * 40, "dirty": True, "date": "2026-12-24T01:00:00Z",
         "machine": {"cpu": "AMD EPYC", "llvm_cpu": "znver5", "cores": 2, "bench_threads1_ms": 3.2}}
    b = {**a, "dirty": False, "date": "2026-12-24T02:00:00Z", "machine": {**a["machine"], "bench_threads1_ms": 3.6}}
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "results.jsonl").write_text(json.dumps({"seed": 0}) + "\n")
    (tmp_path / "sweep" / "provenance.json").write_text(json.dumps({"runs": [{"provenance": a}]}))
    (tmp_path / "rows.json").write_text(json.dumps([{"K": 1, "provenance": b}, {"K": 2}]))
    monkeypatch.setattr(rr, "RESULTS", tmp_path)
    assert rr.own_provenance("sweep") == [a] and rr.own_provenance("rows.json") == [b]
    line = rr.written_with([a, b])
    assert "aaaaaaa (dirty), aaaaaaa" in line and "2026-12-24T01:00:00Z to 2026-12-24T02:00:00Z" in line
    assert "AMD EPYC (znver5), 2 cores" in line and "3.20-3.60 ms" in line
