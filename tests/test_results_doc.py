"""docs/results.md is what benchmarks/render_results.py writes from the committed rows and its
template (benchmarks/results_template.md), each of its tables names the commit, date and machine
its rows were written with, every committed result says where and when it was measured, and the
README's and docs' relative links point at files (and headings) that exist."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
PROVENANCE_KEYS = {"date", "machine", "commit", "commit_source", "planner", "command", "quoted_from"}
OPTIONAL_KEYS = {"commit_corrected_from", "parts"}
TEMPLATE = REPO / "benchmarks" / "results_template.md"
# a generated block's first line (render_results.provenance): date, machine, commit
MEASURED = re.compile(r"^\*Measured (?P<date>.*?\d{4}-\d{2}-\d{2}.*?) on (?P<machine>.+?); "
                      r"rows committed in (?P<commit>[0-9a-f]{7,40})\b")
OWN = re.compile(r"^\*The rows' own provenance \(\d+ records?\): written at [0-9a-f]{7}.*; \d{4}-\d{2}-\d{2}.*; on .+")


def test_results_doc_is_the_scripts_output(tmp_path):
    out = tmp_path / "results.md"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "render_results.py"), "--out", str(out)],
                   check=True, capture_output=True, text=True, timeout=120)
    assert out.read_text() == (REPO / "docs" / "results.md").read_text(), (
        "docs/results.md is stale: run python benchmarks/render_results.py")


def test_every_table_names_the_commit_date_and_machine_of_its_rows():
    """Every generated block of docs/results.md (a {{KIND ...}} line of the template: one table or
    a few, from the rows it names) opens with a provenance line for each result it renders: the
    date, the machine and the commit that wrote the rows, before its first table; every such line
    in docs/results.md is well formed and names a commit of PROVENANCE.json."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import render_results
    provenance = json.loads((RESULTS / "PROVENANCE.json").read_text())
    commits = {e["commit"] for e in provenance["results"].values()}
    blocks = [line[2:-2].split() for line in TEMPLATE.read_text().splitlines()
              if line.startswith("{{") and line.endswith("}}")]
    for kind, *args in blocks:
        if kind in ("planners", "index"):   # the planners' list and the index of provenances
            continue
        lines = render_results.KINDS[kind](*args).strip().splitlines()
        head = lines[:next((n for n, line in enumerate(lines) if line.startswith("|")), len(lines))]
        measured = [MEASURED.match(line) for line in head if line.startswith("*Measured ")]
        assert head and head[0].startswith("*Measured ") and all(measured), (kind, args, lines[0][:100])
        named = [a for a in args if a in provenance["results"]] or [kind]
        assert len(measured) >= len(named), (kind, args)
    text = (REPO / "docs" / "results.md").read_text().splitlines()
    for n, line in enumerate(text):
        if line.startswith("*Measured "):
            m = MEASURED.match(line)
            assert m and m["machine"].strip() and m["commit"] in commits, f"line {n + 1}: {line[:120]}"
        elif line.startswith("*The rows' own provenance"):
            assert OWN.match(line), f"line {n + 1}: {line[:120]}"


def test_the_template_is_named_as_one_and_lives_beside_its_script():
    """benchmarks/results_template.md, not a doc in docs/ by another name; every {{KIND}} it
    uses is one the script renders."""
    assert TEMPLATE.is_file() and not (REPO / "docs" / "results_notes.md").exists()
    text = (REPO / "benchmarks" / "render_results.py").read_text()
    assert "results_template.md" in text and "results_notes" not in text
    kinds = {line[2:-2].split()[0] for line in TEMPLATE.read_text().splitlines()
             if line.startswith("{{") and line.endswith("}}")}
    assert kinds and all(f'"{k}":' in text for k in kinds), kinds


def test_every_result_has_its_provenance():
    provenance = json.loads((RESULTS / "PROVENANCE.json").read_text())
    on_disk = {p.name for p in RESULTS.iterdir() if p.is_dir() or (p.suffix == ".json" and p.name != "PROVENANCE.json")}
    assert on_disk == set(provenance["results"]), "results without provenance, or provenance of no result"
    for name, entry in provenance["results"].items():
        assert PROVENANCE_KEYS <= set(entry) <= PROVENANCE_KEYS | OPTIONAL_KEYS, name
        assert all(isinstance(entry[k], str) and entry[k] for k in set(entry) - {"parts"}), name
        for part in entry.get("parts", {}).values():
            assert re.fullmatch(r"[0-9a-f]{7,40}", part["commit"]), name
        assert entry["planner"] in provenance["planners"], name
        assert re.fullmatch(r"[0-9a-f]{7,40}", entry["commit"]), name


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    heads = re.findall(r"^#+ (.+)$", text, flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_relative_links_point_at_existing_files_and_headings():
    broken = []
    for doc in DOCS:
        text = re.sub(r"```.*?```", "", doc.read_text(), flags=re.S)   # code blocks hold no links
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target):
                continue   # https:, mailto:
            path, _, anchor = target.partition("#")
            dest = (doc.parent / path).resolve() if path else doc
            if not dest.exists():
                broken.append(f"{doc.relative_to(REPO)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{doc.relative_to(REPO)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)
