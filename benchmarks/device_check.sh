#!/usr/bin/env bash
# The GPU device check: one prepared run on a GPU machine that fits 8 minutes of wall time,
# install included (docs/gpu.md "The device check").
#
#   bash benchmarks/device_check.sh --out DIR                 # on the GPU machine
#   bash benchmarks/device_check.sh --wheelhouse WHL --out DIR  # offline: pip --no-index
#   bash benchmarks/device_check.sh --dry-run --out DIR       # the same steps, tiny, on a CPU
#
# Steps, each timed and recorded whatever happens to the others:
#   install  pip install -e ".[cuda]" (--wheelhouse DIR: --no-index --find-links DIR) into the
#            CURRENT environment, skipped when the pinned jax and its CUDA 12 plugin are already
#            importable. Why not a fresh venv: a GPU machine's image usually holds most of the
#            dependencies, and a fresh venv would reinstall them all (the CUDA wheels alone are
#            gigabytes) inside the 8 minutes. --system-jax keeps the machine's own GPU jax
#            (another version or CUDA major) and installs only the project and its other pins.
#   device   nvidia-smi -L, jax.devices(), the CPU model (lscpu).
#   tests    the fast lane on the GPU (pytest -m "not slow"), with a timeout.
#   bench    benchmarks/bench_train.py: paper-state and paper-image-xla steps/s, f32 and bf16.
#   pilot    LAEO vs ORIL on an occluded image dataset (built on this machine's CPU cores in
#            the background while the tests and the benchmark run), 2 seeds each, with as many
#            steps as the time left allows.
# Output (at most 8 files, one folder): OUT/device_check.json (every step's status, seconds and
# findings), OUT/{install,device,tests,bench,pilot}.log, OUT/bench_train_gpu.json and
# OUT/pilot_cells.jsonl. OUT is --out DIR, else $OUT, else ./device_check_out. The exit status
# is nonzero when any step failed; the JSON is written either way.
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
    cat <<'EOF'
Options:
  --out DIR           where the JSON and logs go (default $OUT, else ./device_check_out)
  --wheelhouse DIR    install offline from the wheels in DIR
  --system-jax        keep the environment's GPU jax; install the project without its jax pin
  --dry-run           tiny sizes on the CPU (no CUDA install), the CI check of this script
  --budget SECONDS    wall-time budget (default 480; the pilot is sized to what is left)
  --pilot-dataset N   the pilot's dataset recipe (default fetch_push_occluded_0.1x)
EOF
}

# ------------------------------------------------------------------------------- arguments
out_dir="" wheelhouse="" system_jax=0 dry_run=0 budget=480 pilot_dataset=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --out) out_dir="${2:?--out needs a folder}"; shift 2 ;;
        --wheelhouse) wheelhouse="${2:?--wheelhouse needs a folder of wheels}"; shift 2 ;;
        --system-jax) system_jax=1; shift ;;
        --dry-run) dry_run=1; shift ;;
        --budget) budget="${2:?--budget needs seconds}"; shift 2 ;;
        --pilot-dataset) pilot_dataset="${2:?--pilot-dataset needs a recipe name}"; shift 2 ;;
        -h | --help) usage; exit 0 ;;
        *) echo "device_check.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
if ! [[ "$budget" =~ ^[0-9]+$ ]] || ((budget < 60)); then
    echo "device_check.sh: --budget must be whole seconds >= 60, got '$budget'" >&2
    exit 2
fi
if [[ -n "$wheelhouse" && ! -d "$wheelhouse" ]]; then
    echo "device_check.sh: --wheelhouse $wheelhouse is not a folder of wheels" >&2
    exit 2
fi

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
OUT_DIR="${out_dir:-${OUT:-./device_check_out}}"
mkdir -p "$OUT_DIR"
OUT_DIR="$(cd "$OUT_DIR" && pwd)"
# A rerun into the same folder starts afresh (the logs are appended to as the steps go).
rm -f "$OUT_DIR"/{install,device,tests,bench,pilot}.log "$OUT_DIR"/device_check.json \
    "$OUT_DIR"/bench_train_gpu.json "$OUT_DIR"/pilot_cells.jsonl
PY="${PYTHON:-python}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/device_check.XXXXXX")"  # datasets, step records: not in OUT
STEPS="$WORK/steps.tsv"
: >"$STEPS"
SECONDS=0
export PYTHONUNBUFFERED=1 LAEO_DATA_DIR="$WORK/datasets"
# Every JAX process allocates GPU memory as it goes instead of taking 75% at start: the test
# workers, the benchmark and the two pilot runs share one GPU.
export XLA_PYTHON_CLIENT_PREALLOCATE=false

if ((dry_run)); then
    mode="dry-run" tests_timeout=100 bench_args=(--only small-state --seconds 1)
    keep_after_tests=30 keep_after_bench=15
    pilot_dataset="${pilot_dataset:-fetch_reach_medium_small}" pilot_scale=tiny
    pilot_episodes=1 pilot_overhead_s=15 build_workers=1
    # No bf16-vs-f32 measurement for "auto" on the CPU (the test suite forces f32 too).
    export LAEO_COMPUTE_DTYPE=float32
else
    mode="gpu" tests_timeout=110 bench_args=(--only paper-state paper-image-xla --seconds 8)
    # Seconds kept for the later steps: the bench and a pilot after the tests, a pilot after
    # the bench.
    keep_after_tests=200 keep_after_bench=100
    pilot_dataset="${pilot_dataset:-fetch_push_occluded_0.1x}" pilot_scale=cpu
    pilot_episodes=20 pilot_overhead_s=45 build_workers=10
fi

# ------------------------------------------------------------------------------- recording
# One line per step: name, status (ok / failed / skipped), seconds, detail.
record() { printf '%s\t%s\t%s\t%s\n' "$1" "$2" "$3" "${4:-}" >>"$STEPS"; }

# run_step NAME MAX_S KEEP_S CMD...: run CMD with its output in OUT/NAME.log and record it,
# for at most MAX_S seconds and never into the last KEEP_S of the budget (the later steps'
# share); skipped when under 15 s are left for it. A shell function runs in a subshell and
# applies $step_limit to its own commands (`timeout` runs programs only); it returns at its
# first failing command (set -e is off in there).
run_step() {
    local name="$1" limit="$2" start=$SECONDS rc=0
    local room=$((budget - SECONDS - $3))
    shift 3
    if ((room < limit)); then limit=$room; fi
    if ((limit < 15)); then
        record "$name" skipped 0 "no time left (${SECONDS}s of ${budget}s used)"
        return 0
    fi
    echo "== $name (limit ${limit}s, ${SECONDS}s of ${budget}s used)"
    if [[ "$(type -t "$1")" == function ]]; then
        (step_limit="$limit" "$@") >>"$OUT_DIR/$name.log" 2>&1 || rc=$?
    else
        timeout --kill-after=10 "$limit" "$@" >>"$OUT_DIR/$name.log" 2>&1 || rc=$?
    fi
    if ((rc == 0)); then
        record "$name" ok $((SECONDS - start))
    elif ((rc == 124 || rc == 137)); then
        record "$name" failed $((SECONDS - start)) "timed out after ${limit}s"
    else
        record "$name" failed $((SECONDS - start)) "exit status $rc"
    fi
    echo "   $name: $(tail -n 1 "$STEPS" | cut -f2) in $((SECONDS - start))s"
    return 0
}

step_limit=600  # a step function's time limit (run_step sets it for each step)
build_pid=""
finish() {
    local rc=$?
    trap - EXIT INT TERM
    if [[ -n "$build_pid" ]] && kill -0 "$build_pid" 2>/dev/null; then
        kill -- "$build_pid" 2>/dev/null || true
    fi
    MODE="$mode" BUDGET="$budget" WALL="$SECONDS" STEPS="$STEPS" WORK="$WORK" \
        OUT_DIR="$OUT_DIR" PILOT_DATASET="${pilot_ref:-$pilot_dataset}" python3 - <<'PYEOF' || rc=1
import json, os, re
from pathlib import Path

out, work = Path(os.environ["OUT_DIR"]), Path(os.environ["WORK"])
steps = {}
for line in Path(os.environ["STEPS"]).read_text().splitlines():
    name, status, seconds, detail = (line.split("\t") + [""])[:4]
    steps[name] = {"status": status, "seconds": int(seconds), "detail": detail}
    if (out / f"{name}.log").exists():
        steps[name]["log"] = f"{name}.log"


def read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


summary = {
    "mode": os.environ["MODE"],
    "budget_s": int(os.environ["BUDGET"]),
    "wall_s": int(os.environ["WALL"]),
    "ok": bool(steps) and all(s["status"] != "failed" for s in steps.values()),
    "steps": steps,
    "device": read_json(work / "device.json"),
}
log = out / "tests.log"
lines = log.read_text(errors="replace").splitlines() if log.exists() else []
found = [ln for ln in lines if re.search(r"\d+ (passed|failed|error)", ln)]
summary["tests"] = {"summary": found[-1].strip("= ") if found else None}
bench = read_json(out / "bench_train_gpu.json") or {}
summary["bench"] = [
    {k: row.get(k) for k in ("case", "dtype", "batch", "steps_per_s", "speedup_vs_float32",
                              "compile_s", "loss_finite")}
    for row in bench.get("cases", [])
]
cells = out / "pilot_cells.jsonl"
records = [json.loads(ln) for ln in cells.read_text().splitlines() if ln.strip()] if cells.exists() else []
pilot = {"dataset": os.environ["PILOT_DATASET"], "plan": read_json(work / "pilot_plan.json")}
for rec in records:
    entry = pilot.setdefault(rec["method"], {"steps": rec.get("steps"), "success_rates": {}})
    entry["success_rates"][str(rec.get("seed"))] = rec.get("success_rate")
for method in ("laeo", "oril"):
    rates = [r for r in pilot.get(method, {}).get("success_rates", {}).values() if r is not None]
    if rates:
        pilot[method]["mean"] = sum(rates) / len(rates)
summary["pilot"] = pilot
(out / "device_check.json").write_text(json.dumps(summary, indent=1) + "\n")
print(f"wrote {out / 'device_check.json'}: ok={summary['ok']}, {summary['wall_s']}s")
for name, s in steps.items():
    print(f"  {name:<8} {s['status']:<8} {s['seconds']:>4}s  {s['detail']}")
PYEOF
    if grep -q $'\tfailed\t' "$STEPS"; then
        rc=1
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap finish EXIT
trap 'exit 130' INT TERM

echo "device check ($mode): out $OUT_DIR, budget ${budget}s"

# ------------------------------------------------------------------------------- install
pip_src=()
if [[ -n "$wheelhouse" ]]; then
    # Offline: the wheelhouse holds every wheel (setuptools>=77 too, unless the environment's
    # own is recent enough: the editable build then runs without isolation).
    pip_src=(--no-index --find-links "$wheelhouse" --no-build-isolation)
fi
cuda_ready() {
    "$PY" - <<'PYEOF'
import importlib.metadata as md, tomllib, sys
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
pin = next(d.split("==")[1] for d in deps if d.startswith("jax=="))
have = {p: md.version(p) for p in ("jax", "jaxlib", "jax-cuda12-plugin")}
import jax_cuda12_plugin, laeo_algo  # noqa: F401, E401
sys.exit(0 if set(have.values()) == {pin} else 1)
PYEOF
}
install_system_jax() {
    # The environment's GPU jax stays; the project and its other pinned dependencies go in.
    local deps
    mapfile -t deps < <("$PY" -c 'import tomllib
for d in tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]:
    if not d.startswith("jax"): print(d)')
    "$PY" -c 'import jax; assert jax.default_backend() != "cpu", "no GPU backend in this jax"' &&
        timeout "$step_limit" "$PY" -m pip install "${pip_src[@]}" "${deps[@]}" &&
        timeout "$step_limit" "$PY" -m pip install "${pip_src[@]}" --no-deps -e .
}
{
    echo "python: $(command -v "$PY") ($("$PY" --version 2>&1))"
} >"$OUT_DIR/install.log"
if ((dry_run)) && "$PY" -c 'import jax, laeo_algo' >>"$OUT_DIR/install.log" 2>&1; then
    record install skipped 0 "dry run: jax and laeo already importable"
elif ((dry_run)); then
    run_step install 300 60 "$PY" -m pip install "${pip_src[@]}" -e .
elif ((system_jax)); then
    run_step install 240 240 install_system_jax
elif cuda_ready >>"$OUT_DIR/install.log" 2>&1; then
    record install skipped 0 "the pinned jax and jax-cuda12-plugin are already installed"
else
    run_step install 240 240 "$PY" -m pip install "${pip_src[@]}" -e ".[cuda]"
fi

# ------------------------------------------------------------------------------- device
device_info() {
    if command -v nvidia-smi >/dev/null; then nvidia-smi -L; else echo "nvidia-smi: not found"; fi
    lscpu | grep -m1 'Model name'
    timeout "$step_limit" "$PY" - "$WORK/device.json" <<'PYEOF'
import json, os, platform, subprocess, sys
import jax
devices = jax.devices()
print("jax.devices():", devices)
try:
    cpu = next(ln.split(":", 1)[1].strip() for ln in subprocess.run(
        ["lscpu"], capture_output=True, text=True).stdout.splitlines() if ln.startswith("Model name"))
except (OSError, StopIteration):
    cpu = platform.processor()
info = {
    "backend": jax.default_backend(),
    "devices": [str(d) for d in devices],
    "device_kind": devices[0].device_kind,
    "jax": jax.__version__,
    "cpu_model": cpu,
    "cpu_count": os.cpu_count(),
    "python": platform.python_version(),
}
import importlib.metadata as md, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
info["jax_pinned"] = next(d.split("==")[1] for d in deps if d.startswith("jax=="))
for dist in ("jaxlib", "jax-cuda12-plugin", "jax-cuda13-plugin"):
    try:
        info[dist] = md.version(dist)
    except md.PackageNotFoundError:
        pass
try:
    smi = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total",
                          "--format=csv,noheader"], capture_output=True, text=True, timeout=30)
    info["nvidia_smi"] = smi.stdout.strip().splitlines()
except (OSError, subprocess.SubprocessError):
    pass
json.dump(info, open(sys.argv[1], "w"), indent=1)
print(json.dumps(info))
PYEOF
}
run_step device 90 0 device_info
if ((!dry_run)) && ! grep -q '"backend": "gpu"' "$WORK/device.json" 2>/dev/null; then
    # Everything after this would time the CPU: record why and stop.
    record device failed 0 "jax sees no GPU (see device.log)"
    exit 1
fi

# ------------------------------------------------------------------------------- pilot data
# The pilot's dataset is built on the CPU cores while the GPU runs the tests and benchmark:
# the version the pilot's scale pins (what `laeo investigate` trains on).
pilot_ref="$("$PY" -c 'import sys
from laeo_algo.experiments.specs import SCALES
print(SCALES[sys.argv[1]].dataset_ref(sys.argv[2]))' "$pilot_scale" "$pilot_dataset" 2>>"$OUT_DIR/pilot.log")" ||
    pilot_ref="$pilot_dataset"
echo "pilot dataset: $pilot_ref" >>"$OUT_DIR/pilot.log"
"$PY" -c 'import sys, time
from laeo_data import build
t = time.perf_counter()
path = build.build(sys.argv[1], workers=int(sys.argv[2]), progress=False)
print(f"built {path} in {time.perf_counter() - t:.0f}s")
open(sys.argv[3], "w").write(f"{time.perf_counter() - t:.0f}")' \
    "$pilot_ref" "$build_workers" "$WORK/build_seconds" >>"$OUT_DIR/pilot.log" 2>&1 &
build_pid=$!
build_start=$SECONDS

# ------------------------------------------------------------------------------- tests
if ((dry_run)); then
    tests=(-n 0 tests/test_accelerator_paths.py -k "pin or auto_conv_impl")
else
    # Six xdist workers share the GPU, each capped at 15% of its memory (no preallocation);
    # the other cores build the pilot's dataset.
    tests=()
    export LAEO_TEST_WORKERS=6
fi
run_step tests "$tests_timeout" "$keep_after_tests" env XLA_PYTHON_CLIENT_MEM_FRACTION=0.15 \
    XLA_CLIENT_MEM_FRACTION=0.15 "$PY" -m pytest -q -m "not slow" -p no:cacheprovider "${tests[@]}"

# ------------------------------------------------------------------------------- bench
run_step bench 170 "$keep_after_bench" "$PY" benchmarks/bench_train.py "${bench_args[@]}" --no-jobs \
    --out "$OUT_DIR/bench_train_gpu.json"

# ------------------------------------------------------------------------------- pilot
reserve=15  # for the summary and the processes' exit
left=$((budget - SECONDS - reserve))
build_rc=0 wait_s=$((left - pilot_overhead_s))
if ((wait_s < 1)); then wait_s=1; fi
if ! timeout "$wait_s" tail --pid="$build_pid" -f /dev/null; then
    kill -- "$build_pid" 2>/dev/null || true  # no time left for a pilot on it
fi
wait "$build_pid" || build_rc=$?
build_pid=""
build_detail="$pilot_ref, ${build_workers} workers, beside the tests and bench (pilot.log)"
if ((build_rc == 0)); then
    record build ok "$(cat "$WORK/build_seconds" 2>/dev/null || echo $((SECONDS - build_start)))" \
        "$build_detail"
else
    record build failed $((SECONDS - build_start)) "$build_detail: exit status $build_rc"
fi
left=$((budget - SECONDS - reserve))
# Steps per run: two processes (LAEO, ORIL) side by side, two seeds each in turn; a run costs
# about pilot_overhead_s (load, compile, evaluation) plus its steps at the small preset's rate,
# estimated from the benchmark's paper-image bf16 rate (the small networks are ~3x cheaper).
plan="$(LEFT="$left" OVERHEAD="$pilot_overhead_s" DRY="$dry_run" python3 - \
    "$OUT_DIR/bench_train_gpu.json" "$WORK/pilot_plan.json" <<'PYEOF'
import json, os, sys
left, overhead, dry = (int(os.environ[k]) for k in ("LEFT", "OVERHEAD", "DRY"))
try:
    rows = json.load(open(sys.argv[1]))["cases"]
    base = next(r["steps_per_s"] for r in rows if r["dtype"] == "bfloat16" and
                r["case"] in ("paper-image-xla", "small-state"))
except (OSError, ValueError, KeyError, StopIteration):
    base = 30.0
rate = min(max(3.0 * base, 10.0), 2000.0)
per_run = left / 2 - overhead
steps = 100 if dry else int(max(per_run, 0) * rate) // 50 * 50
steps = min(steps, 20_000)
json.dump({"left_s": left, "steps": steps, "est_steps_per_s": rate, "overhead_s": overhead},
          open(sys.argv[2], "w"))
print(steps, rate)
PYEOF
)" || plan="0 0"
read -r steps rate <<<"$plan"
if ((build_rc != 0)); then
    record pilot failed 0 "the dataset build failed (pilot.log)"
elif ((steps < 100)); then
    record pilot skipped 0 "${left}s left: too little for 2 runs of >= 100 steps"
else
    pilot_run() {  # METHOD: 2 seeds in turn, into its own record store
        timeout "$step_limit" "$PY" -m laeo_algo.cli investigate "$pilot_dataset" --method "$1" --seeds 0 1 \
            --steps "$steps" --points 1 --episodes "$pilot_episodes" --scale "$pilot_scale" \
            --out "$WORK/pilot_$1"
    }
    pilot_both() {
        local pids=() rc=0
        for method in laeo oril; do
            XLA_PYTHON_CLIENT_MEM_FRACTION=0.4 XLA_CLIENT_MEM_FRACTION=0.4 \
                pilot_run "$method" >"$WORK/pilot_$method.log" 2>&1 &
            pids+=($!)
        done
        for pid in "${pids[@]}"; do wait "$pid" || rc=$?; done
        for method in laeo oril; do
            echo "--- $method"
            cat "$WORK/pilot_$method.log"
            cat "$WORK/pilot_$method/investigate_cells.jsonl" >>"$OUT_DIR/pilot_cells.jsonl" \
                2>/dev/null || true
        done
        return "$rc"
    }
    echo "pilot: $steps steps per run (estimated ${rate} steps/s, ${left}s left)" \
        >>"$OUT_DIR/pilot.log"
    run_step pilot "$left" 0 pilot_both
fi
