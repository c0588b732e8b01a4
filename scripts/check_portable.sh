#!/usr/bin/env bash
# Portability check: the test suite on other math-library code paths, and the SITL / real-client
# tests repeatedly on a loaded machine. See README "Portability".
#
#   scripts/check_portable.sh            # all three parts (about 60 min on a 2-core machine)
#   scripts/check_portable.sh aten mkl   # only some: aten, mkl, load
#   LOAD_RUNS=2 scripts/check_portable.sh load
#
# aten: the whole suite with ATEN_CPU_CAPABILITY=default (torch's kernels without AVX2 / AVX-512).
# mkl:  the whole suite with MKL forced onto other code paths (MKL_ENABLE_INSTRUCTIONS=AVX2 and
#       MKL_CBWR=COMPATIBLE: the latter changes MKL's kernels on every CPU, AMD's included, where
#       MKL already runs its AVX2 path).
# load: the SITL and client tests LOAD_RUNS times in a row (default 5) beside two busy processes.
# OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE stay as the machine sets them (older OpenBLAS builds give
# wrong results or crash on some CPUs without them). Exit status: 0 when every part passed.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
RUNS=${LOAD_RUNS:-5}
SITL_TESTS=(tests/test_sitl_*.py tests/test_fly_*.py tests/test_mission_guidance.py tests/test_attitude_estimation.py)
parts=("$@")
[ ${#parts[@]} -eq 0 ] && parts=(aten mkl load)
failed=()
log() { printf '%s check_portable: %s\n' "$(date +%H:%M:%S)" "$*"; }

run_suite() {  # name, then env assignments
    local name=$1; shift
    log "$name: pytest with $*"
    if env "$@" "$PY" -m pytest -q -p no:cacheprovider; then log "$name: passed"; else failed+=("$name"); log "$name: FAILED"; fi
}

for part in "${parts[@]}"; do
    case $part in
        aten) run_suite aten ATEN_CPU_CAPABILITY=default ;;
        mkl) run_suite mkl MKL_ENABLE_INSTRUCTIONS=AVX2 MKL_CBWR=COMPATIBLE ;;
        load)
            # two busy processes, one per core: the SITL, its clients and the test share what is left
            "$PY" -c 'while True: pass' & b1=$!
            "$PY" -c 'while True: pass' & b2=$!
            trap 'kill $b1 $b2 2>/dev/null' EXIT
            for k in $(seq 1 "$RUNS"); do
                log "load: run $k of $RUNS (${SITL_TESTS[*]}) beside 2 busy processes"
                if "$PY" -m pytest -q -p no:cacheprovider "${SITL_TESTS[@]}"; then log "load: run $k passed"
                else failed+=("load run $k"); log "load: run $k FAILED"; fi
            done
            kill $b1 $b2 2>/dev/null; trap - EXIT ;;
        *) echo "check_portable: unknown part '$part' (expected aten, mkl or load)" >&2; exit 2 ;;
    esac
done
if [ ${#failed[@]} -eq 0 ]; then log "all passed: ${parts[*]}"; exit 0; fi
log "failed: ${failed[*]}"; exit 1
