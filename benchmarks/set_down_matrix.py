"""How runs end (issue 31), as figures: every case of tests/test_control_set_down.py flown once
more, `twdrone run` in real time against `twdrone sitl`, each judged on the SITL's truth once
the vehicle has been left alone (2.5 s after the companion exited; the pilot's cases once the
autopilot's own auto-disarm has disarmed it).

    python benchmarks/set_down_matrix.py [--out benchmarks/results/set_down_matrix.json]

One row per case (with its provenance, benchmarks/provenance.py): what ended it, whether the
companion set it down itself, how long that took and how far from its chosen spot the vehicle
stopped, and the truth: speed, collisions, crash, armed, the autopilot's parameters as before.
docs/results.md's "How a run ends" is rendered from these rows.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO / "tests"), str(REPO / "benchmarks")]
from report import write_json  # noqa: E402
from test_control_loop import SitlProcess  # noqa: E402
from test_control_set_down import (CASES, NOT_THE_COMPANIONS, _disarmed_by_the_autopilot,  # noqa: E402
                                   _run)

OUT = REPO / "benchmarks" / "results" / "set_down_matrix.json"


def fly(case: str) -> dict:
    sitl_args, run_args, sets_down = CASES[case]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        sitl = SitlProcess(tmp, *sitl_args)
        try:
            before = sitl.fresh_truth()["params"]
            summary, truth, _ = _run(tmp, sitl, *run_args)
            if case in NOT_THE_COMPANIONS:
                truth = _disarmed_by_the_autopilot(sitl)
        finally:
            sitl.stop()
    sd = summary.get("set_down") or {}
    return {
        "case": case, "stopped_by": summary["stopped_by"], "companion_sets_down": sets_down,
        "set_down_settled": sd.get("settled"), "set_down_s": sd.get("time_s"),
        "from_spot_m": (round(math.dist(truth["state"][0:2], sd["spot"][0:2]), 3)
                        if sd.get("spot") else None),
        "truth_speed_m_s": round(float(np.linalg.norm(truth["state"][6:9])), 3),
        "truth_collisions": truth["collisions"], "truth_crashed": truth["crashed"],
        "truth_armed": truth["armed"], "truth_on_ground": truth["on_ground"],
        "params_as_before": all(truth["params"][k] == v for k, v in before.items()),
        "summary_crashed": summary["crashed"], "summary_stop": summary["stop"],
        "summary_at_rest": (summary.get("at_rest") or {}).get("at_rest"),
        "params_restored": [r["name"] for r in summary["params_restored"] or [] if r["restored"]],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--case", action="append", help="only these cases (default: all)")
    args = ap.parse_args(argv)
    rows = []
    for case in args.case or list(CASES):
        rows.append(fly(case))
        r = rows[-1]
        print(f"{case}: settled {r['set_down_settled']} in {r['set_down_s']} s, {r['from_spot_m']} m "
              f"from the spot; truth speed {r['truth_speed_m_s']} m/s, collisions "
              f"{r['truth_collisions']}, crashed {r['truth_crashed']}, armed {r['truth_armed']}",
              flush=True)
    write_json(args.out, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
