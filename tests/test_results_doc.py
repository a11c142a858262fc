"""docs/results.md is what benchmarks/render_results.py writes from the committed rows, every
committed result says where and when it was measured, and the README's and docs' relative links
point at files (and headings) that exist."""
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
PROVENANCE_KEYS = {"date", "machine", "commit", "planner", "command", "quoted_from"}


def test_results_doc_is_the_scripts_output(tmp_path):
    out = tmp_path / "results.md"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "render_results.py"), "--out", str(out)],
                   check=True, capture_output=True, text=True, timeout=120)
    assert out.read_text() == (REPO / "docs" / "results.md").read_text(), (
        "docs/results.md is stale: run python benchmarks/render_results.py")


def test_every_result_has_its_provenance():
    provenance = json.loads((RESULTS / "PROVENANCE.json").read_text())
    on_disk = {p.name for p in RESULTS.iterdir() if p.is_dir() or (p.suffix == ".json" and p.name != "PROVENANCE.json")}
    assert on_disk == set(provenance["results"]), "results without provenance, or provenance of no result"
    for name, entry in provenance["results"].items():
        assert set(entry) == PROVENANCE_KEYS, name
        assert all(isinstance(v, str) and v for v in entry.values()), name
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
