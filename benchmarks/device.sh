#!/usr/bin/env bash
# GPU run of nbvjax: first check that the GPU computes what the CPU does, then run the benchmarks on the GPU.
#
#   bash benchmarks/device.sh            # on a machine with an NVIDIA GPU (pip install -e ".[dev,cuda]")
#   bash benchmarks/device.sh --dry-run  # anywhere: the CPU stands in for the GPU, every benchmark at its smallest
#
# (a) benchmarks/device_check.py: eq. (9) gains of a batch of views, TSDF fusion of a few frames, batched IK and
#     a short scan, each on the CPU and on the GPU; prints every figure with its tolerance and PASS/FAIL, then a
#     JSON line. The tolerances, and why they are not zero (float32 reductions run in another order on a GPU,
#     FMA contraction, rounded decisions flipping for the odd voxel, ray or IK attempt), are in its docstring.
# (b) benchmarks/tsdf.py, gain.py, ik.py and scan.py in their --quick modes, each ending with its JSON line.
#     With --dry-run JAX_PLATFORMS=cpu hides any accelerator, and ik.py and scan.py shrink further (their own
#     --targets/--seeds and --grasps/--max-views flags) so that the whole script runs in a few minutes on a CPU.
#
# Exit status: 0 when every check passes and every benchmark ran; 1 when a check failed (the benchmarks still
# run: their timings are worth having either way); 2 for no GPU without --dry-run; otherwise the status of the
# first benchmark that failed.
set -uo pipefail

dry_run=0
for arg in "$@"; do
    case "$arg" in
        --dry-run) dry_run=1 ;;
        -h | --help)
            sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "device.sh: unknown argument $arg (use --dry-run or --help)" >&2
            exit 2
            ;;
    esac
done

cd "$(dirname "$0")/.." || exit 2
python=${PYTHON:-python}
out=${NBVJAX_DEVICE_OUT:-$(mktemp -d -t nbvjax_device.XXXXXX)}
start=$(date +%s)

if ((dry_run)); then
    export JAX_PLATFORMS=cpu
    check_args=(--dry-run)
    ik_args=(--quick --targets 64 --seeds 4)
    scan_args=(--quick --grasps 1 --max-views 1 --out "$out/scan")
    echo "== device.sh --dry-run: the CPU stands in for the GPU"
else
    if ! "$python" -c "import jax, sys; sys.exit(0 if jax.devices('gpu') else 1)" 2>/dev/null; then
        echo "device.sh: JAX sees no GPU (pip install -e \".[cuda]\"; nvidia-smi); --dry-run runs without one" >&2
        exit 2
    fi
    command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
    check_args=()
    ik_args=(--quick)
    scan_args=(--quick --out "$out/scan")
fi

echo "== (a) GPU against CPU: benchmarks/device_check.py ${check_args[*]}"
"$python" benchmarks/device_check.py "${check_args[@]}"
check_status=$?

bench_status=0
run_bench() {
    echo "== (b) $*"
    local t0=$SECONDS
    "$python" "$@"
    local status=$?
    echo "== $1: exit $status, $((SECONDS - t0)) s"
    if ((status != 0 && bench_status == 0)); then
        bench_status=$status
    fi
}
run_bench benchmarks/tsdf.py --quick
run_bench benchmarks/gain.py --quick
run_bench benchmarks/ik.py "${ik_args[@]}"
run_bench benchmarks/scan.py "${scan_args[@]}"

echo "== device.sh: checks exit $check_status, benchmarks exit $bench_status, $(($(date +%s) - start)) s in all"
if ((check_status != 0)); then
    exit 1
fi
exit "$bench_status"
