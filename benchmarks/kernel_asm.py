"""What the planner's kernels compile to: packed (SIMD) vs scalar float instructions and the
vectorised loops of score_block (the rollouts, float64 and float32 lanes) and add_block_inputs
(the update's redraw).

    python benchmarks/kernel_asm.py [--base COMMIT] [--json FILE]

Compiles both kernels afresh (a temporary NUMBA_CACHE_DIR: numba cannot inspect cached code)
and counts, in the x86 assembly, instructions on packed floats of the lanes' type (v...pd, or
v...ps for float32 lanes, on xmm/ymm/zmm) and on scalar ones (v...sd / v...ss), and in the LLVM
IR the loops the loop vectoriser emitted (vector.body). The model step's two divisions (the touchdown time -z / z_dot and 1 / h) occur
nowhere else in score_block: packed divisions (vdivpd) mean the model step itself runs on SIMD
lanes (the remaining scalar copies are the loops' fallback versions, taken only when the
runtime overlap checks fail, which distinct allocations never do). --base also counts an
older commit's score_block (checked out into a temporary git worktree; before issue 11 it took
a samples array and had no add_block_inputs). Issue 11 asked for this evidence; docs/results.md's
"Planner timing" section quotes it.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from provenance import provenance, stamp
from report import print_table, write_json

REPO = Path(__file__).resolve().parent.parent

SNIPPET = r"""
import json, re, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import twdrone_mav.planner.kernels as M
from twdrone_mav.planner.planner import Planner
from twdrone_mav.tools.bench import grid_config
p = Planner(grid_config(256, 20, 1))
p.plan(np.zeros(12), 0.0, 0)
x = np.zeros(12); ref = p.horizon_reference(0.0); lo, hi = p.limits(x, 0)
off = M.noise_offsets(p.seed, 0, p.K_pad, p.span)
code = M.score_block.py_func.__code__
extra = (p._samples,) if "samples" in code.co_varnames[:code.co_argcount] else ()  # before issue 11
space = (0,) if "space" in code.co_varnames[:code.co_argcount] else ()  # before issue 20
fence = (p.fence_edges, p.fence_bounds) if "fence" in code.co_varnames[:code.co_argcount] else ()  # issue 19
dist = (p._no_disturbance,) if "dist" in code.co_varnames[:code.co_argcount] else ()  # issue 23
grid = (p.map_grid, p.map_geom) if "grid" in code.co_varnames[:code.co_argcount] else ()  # issue 32
M.score_block(x, *space, p.u_aux, p.u_prev, p.k_aux, p.pool, off, 0, p.noise, p.u_last, lo, hi, ref,
              p.w, p.obstacles, *grid, *fence, p.phys, p.att, *dist, p._costs, p._terms, *extra)
names = ["score_block"]
if hasattr(M, "add_block_inputs"):
    M.add_block_inputs(p.u_aux, p.u_prev, p.k_aux, p.pool, off, p.noise, lo, hi, 0, p.weights,
                       np.zeros((p.T, 4, M.LANES)))
    names.append("add_block_inputs")
if "ft" in code.co_varnames[:code.co_argcount]:   # float32 lanes (planner.precision)
    M.score_block(x, *space, p.u_aux, p.u_prev, p.k_aux, p.pool, off, 0, p.noise, p.u_last, lo, hi,
                  ref, p.w, p.obstacles, *grid, *fence, p.phys, p.att, *dist, p._costs, p._terms, np.float32)
rows = []
for name in names:
    fn = getattr(M, name)
    for sig in fn.signatures:
        asm, ir = fn.inspect_asm(sig), fn.inspect_llvm(sig)
        f32 = "float32" in str(sig[-1])
        if any(r["kernel"] == name and r["lanes"] == ("float32" if f32 else "float64") for r in rows):
            continue   # ft omitted and ft = np.float64: two signatures, the same code
        t = "s" if f32 else "d"
        rows.append({"kernel": name, "checkout": sys.argv[2], "lanes": "float32" if f32 else "float64",
                     "packed": len(re.findall(rf"\bv\w+p{t}\s+%[xyz]mm", asm)),
                     "packed_256_512": len(re.findall(rf"\bv\w+p{t}\s+%[yz]mm", asm)),
                     "scalar": len(re.findall(rf"\bv\w+s{t}\s", asm)),
                     "vector_loops": len(re.findall(r"^vector\.body\d*:", ir, re.M)),
                     "packed_div": len(re.findall(rf"\bvdivp{t}\s", asm)),
                     "scalar_div": len(re.findall(rf"\bvdivs{t}\s", asm)),
                     "calls_in_kernel": len(re.findall(r"\bcall", asm))})
print(json.dumps(rows))
"""


def count(repo: Path, label: str) -> list:
    """The rows of one checkout, each with its provenance (another checkout's: its own commit)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", SNIPPET, str(repo), label], env=env, check=True,
                             capture_output=True, text=True, cwd=repo).stdout
    if Path(repo).resolve() == REPO:
        from twdrone_mav.tools.bench import grid_config
        given = provenance(grid_config(256, 20, 1))   # the SNIPPET's planner
    else:
        given = provenance(repo=repo)
    return [stamp(r, given=given) for r in json.loads(out.strip().splitlines()[-1])]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default=None, help="an older commit to count as well")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    if args.base:
        tmp = tempfile.mkdtemp(prefix="twdrone_asm_")
        subprocess.run(["git", "worktree", "add", "--detach", tmp, args.base], cwd=REPO, check=True,
                       capture_output=True)
        try:
            rows += count(Path(tmp), f"commit {args.base}")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", tmp], cwd=REPO,
                           capture_output=True)
    rows += count(REPO, "this checkout")
    print_table(["checkout", "kernel", "lanes", "packed ops (of which 256/512-bit)", "scalar ops",
                 "vector loops", "packed / scalar divisions"],
                [(r["checkout"], r["kernel"], r["lanes"], f"{r['packed']} ({r['packed_256_512']})",
                  r["scalar"], r["vector_loops"], f"{r['packed_div']} / {r['scalar_div']}")
                 for r in rows])
    write_json(args.json, rows)

if __name__ == "__main__":
    main()
