"""The benchmark scripts' output: a markdown table on stdout, their rows as JSON to a file, each
row with its provenance (benchmarks/provenance.py)."""
import json
from pathlib import Path

from provenance import stamp_doc


def print_table(head, rows):
    """head: the column titles; rows: the cells of each row (already formatted)."""
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(str(c) for c in cells) + " |")


def write_json(path, data, config=None, overrides=()):
    """data as indented JSON to path (nothing when path is None: no --json given). Its rows
    (provenance.records) that carry no provenance yet get one, taken now, of config with
    overrides (benchmarks/provenance.py's convention); a script whose rows differ in config
    stamps each row itself."""
    if path:
        Path(path).write_text(json.dumps(stamp_doc(data, config, overrides), indent=1))
