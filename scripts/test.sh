#!/usr/bin/env bash
# Run the whole test suite (and flake8) in the project's environment.
# Usage: scripts/test.sh [--under-load] [--ci] [extra pytest arguments]
#   --under-load  keep one core busy (a spinning process this script starts and stops) while
#                 the tests run: a busy laptop or robot computer
#   --ci          what CI runs: flake8, the offline tests (two workers), the ROS tests that
#                 are not real time (two workers), then the real-time ROS tests (marker
#                 "realtime", one at a time) with one core kept busy as --under-load does,
#                 then the idle stage: the tests whose claims are made for an idle machine
#                 (IDLE_TESTS), once more with nothing else running, ALMEGA_IDLE_STAGE=1 (they
#                 then assert that they measured it idle)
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
  # The offline tests first, on two workers (pytest-xdist, a file's tests on one worker:
  # module fixtures computed once; the longest files first, test/conftest.py LONG_FILES), with
  # the ROS tests marked offline_stream (mostly offline work, no real-time bound). Each stage
  # has its own ROS domain ids (test/rostest.py).
  echo "[test] offline tests (2 workers)" >&2
  ALMEGA_TEST_DOMAINS=101-200 python -m pytest -q -m "not ros or offline_stream" -n 2 \
    --dist loadfile --no-loadscope-reorder "$@"
  # The ROS tests whose figures do not depend on the load (lockstep runs, in-process nodes,
  # refused start-ups: they wait for events) on two workers, each the other's load. (Three
  # workers took 2:35-3:19 instead of 3:00-3:28, and in two of four clean runs on 2026-12-25
  # one test failed on a race that the heavier load exposed: a first answer lost to
  # discovery, a topic read before another's message arrived. Both are fixed, and three
  # workers passed three clean runs since, at 3:37-4:04 with the stage's CPU at two cores:
  # the work, not the waits, sets the time. Two workers keep the margin.)
  echo "[test] ROS tests, not real time (2 workers)" >&2
  ALMEGA_TEST_DOMAINS=1-60 python -m pytest -q -m "ros and not offline_stream and not realtime" \
    -n 2 --dist loadfile --no-loadscope-reorder "$@"
  # Then those marked realtime (a system against the wall clock, every deadline test) one at a
  # time under load, one core kept busy by a spinning process: their real-time bounds are
  # gated on the other load each measures. (The offline tests of test/core in one process as
  # that load, 2026-12-25, passed three clean runs and then failed two bounds at 0.93-0.95
  # core of measured load; pinned to one CPU, it passed two clean runs and failed the third,
  # twice: the last time, estimates for 96 % of the states reached the test at 0.85 core
  # where the bound is 99 %. A real workload is not a spinner; the bounds are the spinner's.)
  echo "[test] real-time ROS tests under load" >&2
  start_load
  ALMEGA_TEST_DOMAINS=61-100 python -m pytest -q -m "ros and not offline_stream and realtime" "$@"
  stop_load
  echo "[test] idle stage: ${IDLE_TESTS[*]}" >&2
  # The idle claims need an idle machine, and each test first asserts that it measured one
  # ("the machine is not idle"): a run that something else disturbed (a VM neighbour, the
  # system's own housekeeping) is run again, up to five times, each attempt after 3 s below
  # 0.2 core (at most a minute's wait); any other failure fails at once. (The first attempts
  # that failed on 2026-12-25, 0.38-0.94 core, were the tick-sampled /proc/stat's error, not
  # load: the other load is now every process's own CPU, bench/accounting.py.)
  IDLE_LOG="$(mktemp)"
  for attempt in 1 2 3 4 5; do
    # before each attempt, wait (up to 60 s) for 3 s in which the machine ran below 0.2 core
    python -c '
import sys, time
from almega_fto_ros.bench.accounting import machine_busy_s
end = time.monotonic() + 60.0
while True:
    t0, b0 = time.monotonic(), sum(machine_busy_s())
    time.sleep(3.0)
    load = (sum(machine_busy_s()) - b0) / (time.monotonic() - t0)
    if load < 0.2 or time.monotonic() > end:
        print(f"[test] idle stage: the machine ran {load:.2f} core over 3 s", file=sys.stderr)
        break
'
    set +e
    ALMEGA_IDLE_STAGE=1 python -m pytest -q "${IDLE_TESTS[@]}" "$@" >"$IDLE_LOG" 2>&1
    IDLE_RC=$?
    set -e
    cat "$IDLE_LOG"
    if [[ $IDLE_RC == 0 ]] || ! grep -q 'the machine is not idle' "$IDLE_LOG"; then break; fi
    echo "[test] idle stage: the machine was not idle (attempt $attempt of 5)" >&2
  done
  rm -f "$IDLE_LOG"
  exit "$IDLE_RC"
fi
[[ $LOAD == 1 ]] && start_load
python -m pytest -q "$@"
