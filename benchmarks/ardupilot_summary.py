"""Issue 34 part 2: the counts of benchmarks/ardupilot_sweeps.sh's sweeps, in one JSON file.

    python benchmarks/ardupilot_summary.py [--results benchmarks/results] [--json OUT]

For each sweep folder there (ardupilot_paper, _library, _px4_paper, _px4_library) and each scenario: runs,
how many reached the goal, collided, crashed, errored, from the rows (results.jsonl) and, for
the outcome's source, each run's summary.json (its figures are the SITL's ground truth: "sitl
ground truth", where the runs/ folders are still there). Prints it; --json OUT writes it too, with its provenance.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from report import write_json


def tally(folder: Path) -> dict:
    rows = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines() if line.strip()]
    out = {}
    for r in rows:
        s = out.setdefault(r["scenario"], {"runs": 0, "reached": 0, "collided": 0, "crashed": 0,
                                           "errors": 0, "sources": set(), "final_distance_m_max": 0.0})
        s["runs"] += 1
        s["reached"] += bool(r.get("reached_goal"))
        s["collided"] += bool(r.get("collided"))
        s["errors"] += "error" in r
        if r.get("final_distance_m") is not None:
            s["final_distance_m_max"] = max(s["final_distance_m_max"], r["final_distance_m"])
        summary = folder / "runs" / r["scenario"] / r["variant"] / f"seed{r['seed']}" / "summary.json"
        if summary.exists():
            run = json.loads(summary.read_text())
            s["sources"].add(run.get("source"))
            s["crashed"] += bool(run.get("crashed"))
    for s in out.values():
        s["sources"] = sorted(x for x in s["sources"] if x)
    total = {k: sum(s[k] for s in out.values()) for k in ("runs", "reached", "collided", "crashed", "errors")}
    return {"scenarios": out, "total": total,
            "seeds": sorted({r["seed"] for r in rows}), "variants": sorted({r["variant"] for r in rows})}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    report = {f.name: tally(f) for f in sorted(args.results.iterdir())
              if f.name.startswith("ardupilot_") and (f / "results.jsonl").exists()}
    for name in report:
        prov = args.results / name / "provenance.json"
        if prov.exists():
            report[name]["provenance"] = json.loads(prov.read_text())
    write_json(args.json, report)   # stamped with this run's provenance; nothing without --json
    print(json.dumps({k: {"total": v["total"], **{sc: f"{c['reached']}/{c['runs']} reached, "
                                                      f"{c['collided']} collided"
                                                  for sc, c in v["scenarios"].items()}}
                      for k, v in report.items()}, indent=1))


if __name__ == "__main__":
    main()
