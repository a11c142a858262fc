"""The benchmark scripts' output: a markdown table on stdout, their rows as JSON to a file."""
import json
from pathlib import Path


def print_table(head, rows):
    """head: the column titles; rows: the cells of each row (already formatted)."""
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(str(c) for c in cells) + " |")


def write_json(path, data):
    """data as indented JSON to path (nothing when path is None: no --json given)."""
    if path:
        Path(path).write_text(json.dumps(data, indent=1))
