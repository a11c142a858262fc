"""The planned commands of two runs are the bits they were before issue 20's move, as changed
deliberately by issue 23 (the disturbance estimate on by default) and issue 18 (goals in the air).

tests/data/command_digests.json holds the digests recorded on main 759c25f (before the layout
changed), re-recorded on branch disturb (issue 23) and on main d9d93b2 (issue 18), by tests/helpers/command_digest.py, per host CPU: numba compiles for the host, so another
CPU may round differently. On a CPU with no recorded digest, the test checks that two runs agree
bit for bit instead, and says so in a warning.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

from helpers.command_digest import gap_inprocess_digest, host_cpu, paper_mavlink_digest

RECORDED = json.loads((Path(__file__).parent / "data" / "command_digests.json").read_text())


def _recorded():
    found = RECORDED["by_cpu"].get(host_cpu())
    if found is None:
        warnings.warn(f"no digest recorded for CPU {host_cpu()!r}: checking run-to-run identity only")
    return found


def test_paper_scenario_over_mavlink_plans_the_recorded_commands(tmp_path):
    digest = paper_mavlink_digest(tmp_path)
    assert digest.endswith(":500")   # every cycle of the 10 s scenario was read
    recorded = _recorded()
    if recorded is not None:
        assert digest == recorded["paper_mavlink"]
    else:
        assert digest == paper_mavlink_digest(tmp_path / "again")


def test_library_gap_in_process_plans_the_recorded_commands():
    digest = gap_inprocess_digest()
    recorded = _recorded()
    assert digest == (recorded["gap_inprocess"] if recorded is not None else gap_inprocess_digest())
