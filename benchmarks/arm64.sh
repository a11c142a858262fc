#!/usr/bin/env bash
# Issue 34, part 3: the install on an arm64 (aarch64) companion computer, proved under emulation.
#
#   nohup nice -n 19 benchmarks/arm64.sh [--root DIR] [--out DIR] [--tests ARGS|all] [--skip-tests]
#                                        [--rebuild-root] > /tmp/arm64.out 2>&1 &    (as root)
#
# 1. an arm64 Debian bookworm root file system: debootstrap --arch=arm64 --foreign, then its second
#    stage in a chroot, run by qemu-aarch64-static through binfmt_misc (registered here if it is not;
#    without binfmt_misc the second stage cannot run: qemu-user does not follow execve). Built once,
#    reused by later runs (--rebuild-root builds it again). The host's own CAs are trusted in it.
# 2. in the chroot: Debian's python3, python3-venv and pip; the checkout's HEAD (git archive, so no
#    .venv and no uncommitted edits) in /opt/twdrone; a fresh venv /opt/venv; pip install -e
#    '.[test]' with a pip report, from which each package is a wheel (which one) or built (an sdist);
# 3. the planner's compile alone (Planner.warmup, empty cache then warm); the quick start's first
#    command (twdrone sim --out runs/paper) with an empty NUMBA_CACHE_DIR, then again with the cache
#    it left (files counted after each); twdrone replay --check of the first run's log; the
#    planned commands' digests (tests/helpers/command_digest.py); pytest on a subset of the kernel,
#    plant and replay tests (below); this host's own digests and the logs compared with its run;
# 4. OUT/arm64.json (the results: versions, wheel or built per package, each step's time and exit
#    status, reached_goal, the cache, replay, tests, digests), OUT/arm64.log (everything printed),
#    OUT/junit.xml, OUT/summary.json and summary_warm.json (the two runs'), OUT/compare.json (the
#    logs against this host's own run), OUT/steps.tsv. OUT defaults to benchmarks/results/arm64.
#
# Env: ARM64_ROOT (the root file system, default /tmp/twdrone-arm64/rootfs, never in the checkout),
# ARM64_MIRROR (default http://deb.debian.org/debian), ARM64_TESTS (the pytest arguments),
# ARM64_HOST_DIGEST=0 skips this host's own digest run (x86_64, with the checkout's .venv).
# Needs root (debootstrap, chroot, mount) and Debian's debootstrap, qemu-user-static, binfmt-support
# (installed with apt-get when missing). Under emulation it takes about 1.5 hours (docs/arm64.md).
set -euo pipefail
main() {

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
ROOT=${ARM64_ROOT:-/tmp/twdrone-arm64/rootfs}
OUT=$REPO/benchmarks/results/arm64
MIRROR=${ARM64_MIRROR:-http://deb.debian.org/debian}
SUITE=bookworm
# The tests: under emulation the planner runs ~150-200 times slower than on this host (a 20 ms
# cycle takes about a second), so the five relevant files (about 90-170 s here) would take many
# hours, and every test that starts a `twdrone sim` child with a timeout (test_tools_replay's
# lockstep_run, 120 s for a 3 s sim; test_command_digest, two 10 s sims and two gap runs) would fail
# on that timeout alone. The default is the subset below: the kernels against the numpy oracle,
# the plant, the planner's unit tests, the in-process replay tests. What it leaves out is covered
# by the steps above (the paper scenario closed loop, replay --check of a lockstep run, both
# digests) or spawns processes against a timeout. --tests all: the five files whole.
ALL_TESTS="tests/test_planner.py tests/test_planner_oracle.py tests/test_sitl_plant.py tests/test_tools_replay.py tests/test_command_digest.py"
SUBSET="tests/test_sitl_plant.py tests/test_planner_oracle.py tests/test_planner.py
 --deselect tests/test_planner.py::test_closed_loop_paper_scenario
 --deselect tests/test_planner.py::test_bit_identical_across_processes_and_thread_env
 --deselect 'tests/test_planner.py::test_kernel_matches_numpy_oracle[instant-ess]'
 --deselect 'tests/test_planner.py::test_kernel_matches_numpy_oracle[second_order-ess]'
 --deselect 'tests/test_planner.py::test_kernel_matches_numpy_oracle[second_order-fixed]'
 tests/test_tools_replay.py::test_realtime_run_replays_bit_for_bit_with_overruns
 tests/test_tools_replay.py::test_overrun_shift_is_inferred_from_logs_without_late
 tests/test_tools_replay.py::test_errors_and_logs_without_planned_cycles"
TESTS=${ARM64_TESTS:-$SUBSET}
RUN_TESTS=1
REBUILD=0
while [ $# -gt 0 ]; do
    case $1 in
        --root) ROOT=$2; shift 2 ;;
        --out) OUT=$2; shift 2 ;;
        --tests) TESTS=$2; [ "$TESTS" = all ] && TESTS=$ALL_TESTS; shift 2 ;;
        --skip-tests) RUN_TESTS=0; shift ;;
        --rebuild-root) REBUILD=1; shift ;;
        -h|--help) sed -n '2,28p' "$0"; exit 0 ;;
        *) echo "arm64.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
ROOT=$(realpath -m "$ROOT")
case $ROOT/ in "$REPO"/*) echo "arm64.sh: the root file system must not be in the checkout ($ROOT)" >&2; exit 2 ;; esac
[ "$(id -u)" = 0 ] || { echo "arm64.sh: needs root (debootstrap, chroot, mount)" >&2; exit 2; }

: > "$OUT/arm64.log"
exec > >(tee -a "$OUT/arm64.log") 2>&1
STEPS=$OUT/steps.tsv
printf 'step\trc\tseconds\n' > "$STEPS"
say() { printf '\n=== %s  %s\n' "$(date -u +%FT%TZ)" "$*"; }
# step NAME CMD...: runs CMD, appends NAME, its exit status and wall seconds to steps.tsv; never exits
step() {
    local name=$1; shift
    say "$name: $*"
    local t0 rc=0
    t0=$(date +%s.%N)
    "$@" || rc=$?
    printf '%s\t%s\t%s\n' "$name" "$rc" "$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')" >> "$STEPS"
    say "$name: exit $rc"
    return 0
}
step_rc() { awk -F'\t' -v n="$1" '$1 == n { rc = $2 } END { print rc }' "$STEPS"; }

# ---- host tools -------------------------------------------------------------------------------
need=()
command -v debootstrap >/dev/null || need+=(debootstrap)
[ -x /usr/bin/qemu-aarch64-static ] || need+=(qemu-user-static)
command -v update-binfmts >/dev/null || need+=(binfmt-support)
if [ ${#need[@]} -gt 0 ]; then
    say "apt-get install ${need[*]}"
    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}"
fi

# ---- binfmt_misc: aarch64 ELF files run by qemu-aarch64-static ---------------------------------
# With the F flag the kernel opens the interpreter once, at registration, so it also works inside
# the chroot; a copy in the chroot's /usr/bin serves the explicit fallback and older kernels.
BINFMT=none
[ -e /proc/sys/fs/binfmt_misc/register ] || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc 2>/dev/null || true
if [ -e /proc/sys/fs/binfmt_misc/register ] && [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then
    update-binfmts --enable qemu-aarch64 2>/dev/null || true
fi
if [ -e /proc/sys/fs/binfmt_misc/register ] && [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then
    printf '%s' ':qemu-aarch64:M::\x7fELF\x02\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\xb7\x00:\xff\xff\xff\xff\xff\xff\xff\x00\xff\xff\xff\xff\xff\xff\xff\xff\xfe\xff\xff\xff:/usr/bin/qemu-aarch64-static:F' \
        > /proc/sys/fs/binfmt_misc/register 2>/dev/null || true
fi
if grep -qs '^enabled' /proc/sys/fs/binfmt_misc/qemu-aarch64; then
    BINFMT=binfmt_misc
    say "binfmt_misc: qemu-aarch64 registered ($(sed -n 's/^interpreter //p; s/^flags: //p' /proc/sys/fs/binfmt_misc/qemu-aarch64 | tr '\n' ' '))"
else
    say "binfmt_misc: qemu-aarch64 cannot be registered here; only programs started by hand through qemu-aarch64-static would run"
fi

# ---- 1. the root file system -------------------------------------------------------------------
umount_all() {
    for m in dev/pts dev sys proc; do
        mountpoint -q "$ROOT/$m" 2>/dev/null && umount -R "$ROOT/$m" 2>/dev/null || true
    done
}
trap umount_all EXIT
trap 'exit 143' TERM
trap 'exit 130' INT
mount_all() {
    mountpoint -q "$ROOT/proc" || mount -t proc proc "$ROOT/proc"
    mountpoint -q "$ROOT/sys" || mount -t sysfs sysfs "$ROOT/sys"
    if ! mountpoint -q "$ROOT/dev"; then mount --rbind /dev "$ROOT/dev"; mount --make-rslave "$ROOT/dev"; fi
    cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf"
}
# the host's own certificate authorities (a TLS-intercepting proxy's, as in this project's
# sandbox) trusted in the chroot too, or pip cannot reach PyPI
trust_host_cas() {
    if ls /usr/local/share/ca-certificates/*.crt >/dev/null 2>&1; then
        mkdir -p "$ROOT/usr/local/share/ca-certificates" &&
        cp /usr/local/share/ca-certificates/*.crt "$ROOT/usr/local/share/ca-certificates/" &&
        chroot "$ROOT" /usr/sbin/update-ca-certificates
    fi
}
if [ "$REBUILD" = 1 ] && [ -e "$ROOT/.twdrone-rootfs-done" ]; then rm -f "$ROOT/.twdrone-rootfs-done"; fi
PKGS=python3,python3-venv,python3-pip,python3-dev,build-essential,ca-certificates
debootstrap_first() {
    mkdir -p "$ROOT" && touch "$ROOT/.twdrone-rootfs-partial" &&
    debootstrap --arch=arm64 --foreign --variant=minbase --include="$PKGS" "$SUITE" "$ROOT" "$MIRROR" &&
    install -m 0755 /usr/bin/qemu-aarch64-static "$ROOT/usr/bin/qemu-aarch64-static"
}
debootstrap_second() {
    if [ "$BINFMT" = binfmt_misc ]; then
        chroot "$ROOT" /debootstrap/debootstrap --second-stage
    else
        # no binfmt: the first program runs through qemu by hand, but qemu-user does not follow
        # execve, so every program the second stage starts fails with "Exec format error"
        chroot "$ROOT" /usr/bin/qemu-aarch64-static /bin/bash /debootstrap/debootstrap --second-stage
    fi
}
if [ ! -e "$ROOT/.twdrone-rootfs-done" ]; then
    if [ -d "$ROOT" ] && [ -n "$(ls -A "$ROOT")" ] && [ ! -e "$ROOT/.twdrone-rootfs-partial" ]; then
        echo "arm64.sh: $ROOT is not empty and not a root file system of this script: not removing it" >&2; exit 2
    fi
    umount_all; rm -rf "$ROOT"
    step rootfs_first_stage debootstrap_first
    [ "$(step_rc rootfs_first_stage)" = 0 ] || { echo "arm64.sh: debootstrap's first stage failed" >&2; exit 1; }
    step rootfs_second_stage debootstrap_second
    [ "$(step_rc rootfs_second_stage)" = 0 ] || { echo "arm64.sh: debootstrap's second stage failed (binfmt: $BINFMT)" >&2; exit 1; }
    echo "deb $MIRROR $SUITE main" > "$ROOT/etc/apt/sources.list"
    date -u +%FT%TZ > "$ROOT/.twdrone-rootfs-done"
else
    say "root file system $ROOT already built on $(cat "$ROOT/.twdrone-rootfs-done") (--rebuild-root to build it again)"
fi
mount_all
step trust_host_cas trust_host_cas

# in_chroot SCRIPT: bash -c SCRIPT in /opt/twdrone inside the chroot, with a clean environment
NUMBA_CACHE=/var/cache/twdrone-numba
in_chroot() {
    chroot "$ROOT" /usr/bin/env -i HOME=/root LANG=C.UTF-8 TERM=dumb \
        PATH=/opt/venv/bin:/usr/local/bin:/usr/bin:/bin:/usr/sbin:/sbin \
        NUMBA_CACHE_DIR=$NUMBA_CACHE MPLBACKEND=Agg PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_DEFAULT_TIMEOUT=180 \
        PIP_CERT=/etc/ssl/certs/ca-certificates.crt SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt \
        /bin/bash -c "cd /opt/twdrone && $1"
}

# ---- 2. the checkout and the install ------------------------------------------------------------
COMMIT=$(git -C "$REPO" rev-parse HEAD)
DIRTY=$(git -C "$REPO" status --porcelain --untracked-files=no | wc -l)
copy_checkout() {
    rm -rf "$ROOT/opt/twdrone" "$ROOT/opt/out"
    mkdir -p "$ROOT/opt/twdrone" "$ROOT/opt/out"
    git -C "$REPO" archive --format=tar "$COMMIT" | tar -x -C "$ROOT/opt/twdrone"
}
step copy_checkout copy_checkout
step uname in_chroot 'uname -m | tee /opt/out/uname_m; python3 --version; pip3 --version'
step venv in_chroot 'rm -rf /opt/venv && python3 -m venv /opt/venv && /opt/venv/bin/pip --version'
step pip_install in_chroot "pip install --report /opt/out/pip-report.json -e '.[test]'"
[ "$(step_rc pip_install)" = 0 ] || { echo "arm64.sh: pip install failed (see above)" >&2; exit 1; }
step versions in_chroot 'python - <<"EOF" > /opt/out/versions.json
import json, platform, sys
import numpy, numba, llvmlite, llvmlite.binding as llvm, zstandard, orjson, pymavlink, mcap
from importlib.metadata import version
print(json.dumps({"machine": platform.machine(), "python": sys.version.split()[0],
                  "numpy": numpy.__version__, "numba": numba.__version__,
                  "llvmlite": llvmlite.__version__, "zstandard": zstandard.__version__,
                  "orjson": orjson.__version__, "pymavlink": version("pymavlink"), "mcap": version("mcap"),
                  "mujoco": version("mujoco"), "mavsdk": version("mavsdk"), "foxglove-sdk": version("foxglove-sdk"),
                  "llvm_host_cpu": llvm.get_host_cpu_name(),
                  "numba_threads": numba.config.NUMBA_NUM_THREADS, "numba_threading_layer_default": numba.config.THREADING_LAYER}))
EOF
cat /opt/out/versions.json'

# ---- 3. the quick start, the cache, replay, digests, tests --------------------------------------
# the planner's compile alone: Planner(paper).warmup() in a fresh process, with an empty cache, then
# with the cache the first left (its own cache dir, so the quick start below still starts cold)
PROBE='import json, sys, time
t0 = time.perf_counter()
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import load_config
t1 = time.perf_counter()
p = Planner(load_config(None, []))
p.warmup()
t2 = time.perf_counter()
print(json.dumps({"import_s": round(t1 - t0, 2), "warmup_s": round(t2 - t1, 2)}))'
rm -rf "${ROOT:?}/var/cache/twdrone-numba-probe"
for run in cold warm; do
    step "planner_warmup_$run" in_chroot "NUMBA_CACHE_DIR=/var/cache/twdrone-numba-probe python -c '$PROBE' | tee /opt/out/planner_warmup_$run.json"
done
count_cache() { find "$ROOT$NUMBA_CACHE" -type f 2>/dev/null | wc -l; }
rm -rf "${ROOT:?}$NUMBA_CACHE"
# the README's first command, as it is (no --set): the paper scenario against the bundled SITL
step sim_cold in_chroot 'twdrone sim --out runs/paper'
CACHE_COLD=$(count_cache)
CACHE_COLD_NBI=$(find "$ROOT$NUMBA_CACHE" -name '*.nbi' 2>/dev/null | wc -l)
step sim_warm in_chroot 'twdrone sim --out runs/paper_warm'
CACHE_WARM=$(count_cache)
# the run's folder, not log.mcap: a run longer than log.segment_s (600 s of wall time, the cold run
# under emulation) is in several files, and log.mcap alone is only its first part
step replay_check in_chroot 'twdrone replay --check runs/paper'
# the digests of tests/helpers/command_digest.py. paper_mavlink: the helper's own run (seed 0,
# lockstep stall timeout 600 s, kept in runs/digestN/paper), digested over all the segments of the
# run (the helper reads log.mcap only, and a run longer than log.segment_s = 600 s of wall time goes
# on in log.0002.mcap). In lockstep the commands still depend on wall time in one place: the
# companion takes its state from LOCAL_POSITION_NED (float32 velocity) instead of ODOMETRY when
# those arrived ODOMETRY_PREFERENCE_S = 1 s of wall time later (link/telemetry.py), which a cycle
# slower than about 1 s (this emulator on a loaded host) brings about. So each run counts the
# cycles whose velocity is exactly float32 and nonzero, and the digest run is tried again, up to
# ARM64_DIGEST_TRIES times (default 3), until one has none. Also: the same digest of the quick
# start's two runs, and gap_inprocess (in process: no MAVLink, no wall time).
step digests in_chroot "DIGEST_TRIES=${ARM64_DIGEST_TRIES:-3} "'python - <<"EOF" > /opt/out/digests.json
import json, os, sys
from pathlib import Path
import numpy as np
from mcap.reader import make_reader
sys.path.insert(0, "tests")
import helpers.command_digest as cd
from helpers.command_digest import gap_inprocess_digest, host_cpu, paper_mavlink_digest
from twdrone_mav.evidence.run_folders import segments
def run_digest(folder):
    """log_command_digest over all the segments of a run, in order, into one hash"""
    h, n = cd.hashlib.sha256(), 0
    class H:   # the loop of the helper, fed one segment at a time into one hash
        def sha256(self):
            return h
    real = cd.hashlib
    cd.hashlib = H()
    try:
        for seg in segments(folder):
            n += int(cd.log_command_digest(seg).rsplit(":", 1)[1])
    finally:
        cd.hashlib = real
    return f"{h.hexdigest()}:{n}"
def from_local_position(folder):
    n = 0
    for seg in segments(folder):
        with open(seg, "rb") as f:
            for _, _, m in make_reader(f).iter_messages(topics=["/twdrone/cycle"]):
                v = json.loads(m.data)["state"]["xi_dot"]
                n += any(v) and all(float(np.float32(x)) == x for x in v)
    return n
def run(folder):
    try:
        return {"digest": run_digest(folder), "segments": len(segments(folder)),
                "cycles_with_state_from_local_position_ned": from_local_position(folder)}
    except Exception as e:
        return {"error": repr(e)}
d = {"cpu": host_cpu(), "tries": []}
for i in range(1, int(os.environ["DIGEST_TRIES"]) + 1):
    try:
        helper = paper_mavlink_digest(Path(f"runs/digest{i}"))
    except Exception as e:
        helper = f"error: {e!r}"
    t = {"folder": f"runs/digest{i}/paper", "helper_as_it_is": helper, **run(f"runs/digest{i}/paper")}
    d["tries"].append(t)
    if t.get("cycles_with_state_from_local_position_ned") == 0:
        break
clean = [t for t in d["tries"] if t.get("cycles_with_state_from_local_position_ned") == 0]
d["paper_mavlink"] = (clean or d["tries"])[-1].get("digest")
d["paper_mavlink_clean"] = bool(clean)
d["quick_start_cold_cache"] = run("runs/paper")
d["quick_start_warm_cache"] = run("runs/paper_warm")
d["gap_inprocess"] = gap_inprocess_digest()
print(json.dumps(d, indent=1))
EOF
cat /opt/out/digests.json'
for f in summary.json; do cp "$ROOT/opt/twdrone/runs/paper/$f" "$OUT/$f" 2>/dev/null || true; done
if [ "$RUN_TESTS" = 1 ]; then
    step pytest in_chroot "python -m pytest -p no:cacheprovider -rfEs --durations=30 --junitxml=/opt/out/junit.xml ${TESTS//$'\n'/ }"
fi
cp "$ROOT"/opt/out/*.json "$ROOT/opt/out/uname_m" "$OUT"/ 2>/dev/null || true
cp "$ROOT/opt/twdrone/runs/paper_warm/summary.json" "$OUT/summary_warm.json" 2>/dev/null || true
cp "$ROOT/opt/out/junit.xml" "$OUT/junit.xml" 2>/dev/null || true

# this host's own (x86_64) digests with the checkout's .venv and a scratch numba cache, and the
# logs compared: where arm64's commands first differ from this host's and by how much, and in how
# many cycles the companion took its state from LOCAL_POSITION_NED (float32 velocity) instead of
# ODOMETRY: link/telemetry.py prefers ODOMETRY unless the other parts arrived
# ODOMETRY_PREFERENCE_S = 1 s of wall time later, so a cycle slower than about 1 s changes the state
if [ "${ARM64_HOST_DIGEST:-1}" = 1 ] && [ -x "$REPO/.venv/bin/python" ]; then
    host_compare() {
        local d rc=0; d=$(mktemp -d)
        (cd "$REPO" && NUMBA_CACHE_DIR=$d/numba "$REPO/.venv/bin/python" - "$d" "$ROOT/opt/twdrone/runs" > "$OUT/compare.json" <<'PYEOF'
import json, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, "tests")
from helpers.command_digest import log_command_digest, gap_inprocess_digest, host_cpu, paper_mavlink_digest
from mcap.reader import make_reader
tmp, runs = Path(sys.argv[1]), Path(sys.argv[2])
host = {"cpu": host_cpu(), "paper_mavlink": paper_mavlink_digest(tmp), "gap_inprocess": gap_inprocess_digest()}
from twdrone_mav.evidence.run_folders import segments
def cycles(folder):
    out = []
    for seg in segments(folder):
        with open(seg, "rb") as f:
            out += [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/twdrone/cycle"])]
    return out
def cmd(r):
    return np.array([r["command"]["f"], *r["command"]["eta_d"]]) if r.get("command") else np.full(4, np.nan)
ref = cycles(tmp / "paper")
logs = {"this host, digest run": tmp / "paper",
        **{f"arm64, digest run {p.parent.name[6:]}": p for p in sorted(runs.glob("digest*/paper"))},
        "arm64, quick start, cold cache": runs / "paper", "arm64, quick start, warm cache": runs / "paper_warm"}
out = {}
for name, p in logs.items():
    try:
        c = cycles(p)
    except Exception as e:
        out[name] = {"error": repr(e)}
        continue
    lpn = [r["cycle"] for r in c if any(r["state"]["xi_dot"])
           and all(float(np.float32(v)) == v for v in r["state"]["xi_dot"])]
    gaps = np.diff([r["t_wall"] for r in c])
    diff = [float(np.max(np.abs(cmd(a) - cmd(b)))) for a, b in zip(c, ref)]
    first = next((i for i, x in enumerate(diff) if x != 0), None)
    out[name] = {"segments": len(segments(p)), "cycles": len(c),
                 "cycles_with_state_from_local_position_ned": len(lpn), "first_such_cycles": lpn[:10],
                 "max_wall_s_between_cycles": round(float(gaps.max()), 3) if len(gaps) else None,
                 "vs_this_host": {"first_differing_cycle": first, "max_abs_command_diff": max(diff) if diff else None}}
print(json.dumps({"host": host, "logs": out}, indent=1))
PYEOF
        ) || rc=$?
        rm -rf "$d"; cat "$OUT/compare.json"; return $rc
    }
    step host_compare host_compare
fi

# ---- 4. the results ----------------------------------------------------------------------------
umount_all
say "results"
python3 - "$OUT" "$REPO" "$COMMIT" "$DIRTY" "$BINFMT" "$CACHE_COLD" "$CACHE_COLD_NBI" "$CACHE_WARM" "$TESTS" "$ROOT" <<'EOF'
import json, sys, datetime, os, re, platform
import xml.etree.ElementTree as ET
out, repo, commit, dirty, binfmt, cache_cold, cache_cold_nbi, cache_warm, tests, root = sys.argv[1:]
def load(name, default=None):
    try:
        with open(os.path.join(out, name)) as f:
            return json.load(f)
    except (OSError, ValueError):
        return default
steps = {}
with open(os.path.join(out, "steps.tsv")) as f:
    next(f)
    for line in f:
        n, rc, s = line.rstrip("\n").split("\t")
        steps[n] = {"rc": int(rc), "seconds": float(s)}
# wheel or built, from pip's report: the archive pip took for each package
packages = {}
for item in (load("pip-report.json") or {}).get("install", []):
    meta, info = item["metadata"], item.get("download_info", {})
    url = info.get("url", "")
    name = meta["name"].lower()
    if "dir_info" in info:
        kind, archive = "local (editable)", url
    elif url.endswith(".whl"):
        kind, archive = "wheel", url.rsplit("/", 1)[-1]
    else:
        kind, archive = "built from sdist", url.rsplit("/", 1)[-1]
    packages[name] = {"version": meta["version"], "install": kind, "archive": archive}
tests_result = None
try:
    r = ET.parse(os.path.join(out, "junit.xml")).getroot()
    suites = [r] if r.tag == "testsuite" else list(r)
    t = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")}
    failed = [f"{c.get('classname')}::{c.get('name')}" for s in suites for c in s.iter("testcase")
              if c.find("failure") is not None or c.find("error") is not None]
    tests_result = {"arguments": " ".join(tests.split()), "collected": t["tests"],
                    "passed": t["tests"] - t["failures"] - t["errors"] - t["skipped"],
                    "failed": t["failures"], "errors": t["errors"], "skipped": t["skipped"],
                    "not_passed": failed, "seconds": steps.get("pytest", {}).get("seconds")}
except (OSError, ET.ParseError):
    pass
summary = load("summary.json") or {}
digests = load("digests.json") or {}
recorded = json.load(open(os.path.join(repo, "tests/data/command_digests.json")))["by_cpu"]
compare = load("compare.json") or {}
host = compare.get("host")
x86 = {f"recorded {cpu}": v for cpu, v in recorded.items()}
if host:
    x86[f"this host {host.get('cpu')}"] = host
cmp = {}
for key in ("paper_mavlink", "gap_inprocess"):
    mine = digests.get(key)
    cmp[key] = {"arm64": mine, "equals": {src: (mine == v.get(key)) for src, v in x86.items()}}
def dig(r):
    return r.get("digest") if isinstance(r, dict) else None
arm_runs = {f"digest run {i + 1}": t for i, t in enumerate(digests.get("tries", []))}
arm_runs["quick start, cold cache"] = digests.get("quick_start_cold_cache")
arm_runs["quick start, warm cache"] = digests.get("quick_start_warm_cache")
cmp["paper_mavlink"]["clean"] = digests.get("paper_mavlink_clean")
cmp["paper_mavlink"]["arm64_runs"] = arm_runs
clean = {dig(r) for r in arm_runs.values() if isinstance(r, dict) and r.get("cycles_with_state_from_local_position_ned") == 0}
cmp["paper_mavlink"]["arm64_runs_without_local_position_ned_cycles_agree"] = (len(clean) == 1) if clean else None
cmp["paper_mavlink"]["arm64_runs_without_local_position_ned_cycles"] = sum(
    1 for r in arm_runs.values() if isinstance(r, dict) and r.get("cycles_with_state_from_local_position_ned") == 0)
cmp["logs"] = compare.get("logs")
versions = load("versions.json") or {}
res = {
    "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    "commit": commit, "uncommitted_tracked_files_not_copied": int(dirty),
    "host": {"machine": platform.machine(), "kernel": platform.release(), "binfmt": binfmt},
    "rootfs": {"path": root, "debian": "bookworm arm64 (debootstrap --foreign --variant=minbase, second stage in the chroot)"},
    "chroot_uname_m": open(os.path.join(out, "uname_m")).read().strip() if os.path.exists(os.path.join(out, "uname_m")) else None,
    "versions": versions,
    "packages": packages,
    "steps": steps,
    "quick_start": {"command": "twdrone sim --out runs/paper", "rc": steps.get("sim_cold", {}).get("rc"),
                    "reached_goal": summary.get("reached_goal"),
                    "final_distance_m": summary.get("final_distance_m"), "collisions": summary.get("collisions"),
                    "cycles": summary.get("cycles"), "overruns": summary.get("overruns"),
                    "plan_ms": summary.get("plan_ms"), "stopped_by": summary.get("stopped_by"),
                    "seconds_cold_cache": steps.get("sim_cold", {}).get("seconds"),
                    "seconds_warm_cache": steps.get("sim_warm", {}).get("seconds"),
                    "warm_rc": steps.get("sim_warm", {}).get("rc")},
    "numba_cache": {"dir": "/var/cache/twdrone-numba", "files_after_cold_run": int(cache_cold),
                    "index_files_after_cold_run": int(cache_cold_nbi), "files_after_warm_run": int(cache_warm),
                    "reused": int(cache_cold) > 0 and cache_cold == cache_warm,
                    "planner_warmup_cold_cache": load("planner_warmup_cold.json"),
                    "planner_warmup_warm_cache": load("planner_warmup_warm.json")},
    "replay_check": {"rc": steps.get("replay_check", {}).get("rc"), "passed": steps.get("replay_check", {}).get("rc") == 0,
                     "seconds": steps.get("replay_check", {}).get("seconds")},
    "tests": tests_result,
    "digests": {"cpu": digests.get("cpu"), "x86_64": x86, **cmp},
}
if packages and os.path.exists(os.path.join(out, "pip-report.json")):
    os.remove(os.path.join(out, "pip-report.json"))   # 1.6 MB; its gist is "packages" (the chroot keeps it)
with open(os.path.join(out, "arm64.json"), "w") as f:
    json.dump(res, f, indent=1)
    f.write("\n")
print(json.dumps({k: res[k] for k in ("chroot_uname_m", "quick_start", "numba_cache", "replay_check", "tests", "digests")}, indent=1))
EOF
say "done: $OUT/arm64.json"
}
main "$@"
