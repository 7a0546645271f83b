#!/usr/bin/env bash
# Run the whole test suite (and flake8) in the project's environment.
# Usage: scripts/test.sh [--under-load] [--ci] [extra pytest arguments]
#   --under-load  keep one core busy (a spinning process this script starts and stops) while
#                 the tests run: a busy laptop or robot computer
#   --ci          what CI runs: flake8, the offline tests (two workers), then the ROS tests
#                 (marker "ros") once under that load, then the idle stage: the tests whose
#                 claims are made for an idle machine (IDLE_TESTS), once more with nothing
#                 else running, ALMEGA_IDLE_STAGE=1 (they then assert that they measured it idle)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
# One BLAS thread per process: the tests' matrices are small, and OpenBLAS's spinning worker
# threads only fight the other pytest worker and the load process for the two cores (the
# offline stage took 3:44 with them, 2:58 without, on two workers).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
LOAD=0
CI_MODE=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --under-load) LOAD=1; shift ;;
    --ci) CI_MODE=1; shift ;;
    *) break ;;
  esac
done
LOAD_PID=""
#: The idle claims: the short wire-accuracy run (within 2x the offline maximum) and the soak's
#: real-time rate (80 % of 250 Hz, < 10 % of the ticks late).
IDLE_TESTS=(test/ros/test_wire_accuracy.py
            "test/ros/test_load_and_shutdown.py::test_soak_memory_is_flat_nothing_is_lost_and_overruns_are_rare")
start_load() {
  python -c 'while True: pass' &
  LOAD_PID=$!
  echo "[test] load: pid $LOAD_PID keeps one core busy" >&2
}
stop_load() {
  if [[ -n "$LOAD_PID" ]]; then kill "$LOAD_PID" 2>/dev/null || true; wait "$LOAD_PID" 2>/dev/null || true; LOAD_PID=""; fi
}
trap stop_load EXIT
echo "[test] flake8" >&2
python -m flake8 almega_fto_ros test urdf setup.py
if [[ $CI_MODE == 1 ]]; then
  # CI requires the compiled kernel: without it the kernel's tests fail (not skip), so a
  # broken build cannot pass as the Python path (test/core/test_kernel.py)
  export ALMEGA_FTO_REQUIRE_KERNEL=1
  # the offline tests on two workers (pytest-xdist), a file's tests on one of them (module
  # fixtures computed once); the ROS tests stay serial: their real-time bounds are per test
  echo "[test] offline tests (2 workers)" >&2
  python -m pytest -q -m "not ros" -n 2 --dist loadfile "$@"
  echo "[test] ROS tests under load" >&2
  start_load
  python -m pytest -q -m ros "$@"
  stop_load
  echo "[test] idle stage: ${IDLE_TESTS[*]}" >&2
  ALMEGA_IDLE_STAGE=1 python -m pytest -q "${IDLE_TESTS[@]}" "$@"
  exit 0
fi
[[ $LOAD == 1 ]] && start_load
python -m pytest -q "$@"
