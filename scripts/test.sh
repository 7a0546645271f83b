#!/usr/bin/env bash
# Run the whole test suite (and flake8) in the project's environment.
# Usage: scripts/test.sh [--under-load] [--ci] [extra pytest arguments]
#   --under-load  keep one core busy (a spinning process this script starts and stops) while
#                 the tests run: a busy laptop or robot computer
#   --ci          what CI runs: flake8, the offline tests outside test/core (two workers),
#                 the ROS tests that are not real time (three workers), then the real-time ROS
#                 tests (marker "realtime", one at a time) with one core kept busy: by the
#                 offline tests of test/core (one process pinned to one CPU), then by a
#                 spinning process on that CPU,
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
start_load() {  # [CPU]: pinned to that CPU
  if [[ $# -gt 0 ]]; then taskset -c "$1" python -c 'while True: pass' &
  else python -c 'while True: pass' &
  fi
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
  # The offline tests outside test/core first, on two workers (pytest-xdist, a file's tests on
  # one worker: module fixtures computed once), with the ROS tests marked offline_stream
  # (mostly offline work, no real-time bound). Each stage has its own ROS domain ids
  # (test/rostest.py).
  echo "[test] offline tests outside test/core (2 workers)" >&2
  ALMEGA_TEST_DOMAINS=101-200 python -m pytest -q -m "not ros or offline_stream" -n 2 \
    --dist loadfile --no-loadscope-reorder --ignore=test/core "$@"
  # The ROS tests whose figures do not depend on the load (lockstep runs, in-process nodes,
  # refused start-ups: they wait for events) on three workers, each the others' load (three
  # took 2:35-3:19 against two's 3:00-4:03; in two of four clean runs on 2026-12-25 the
  # heavier load exposed a race, a first answer lost to discovery and a topic read before
  # another's message arrived, both fixed since).
  echo "[test] ROS tests, not real time (3 workers)" >&2
  ALMEGA_TEST_DOMAINS=1-60 python -m pytest -q -m "ros and not offline_stream and not realtime" \
    -n 3 --dist loadfile --no-loadscope-reorder "$@"
  # Then those marked realtime (a system against the wall clock, every deadline test) one at a
  # time under load, one core kept busy: by the offline tests of test/core in one process
  # pinned to one CPU (taskset: it and every process it starts can never take more than that
  # core), then, if they end first, by a spinning process pinned to the same CPU. The
  # real-time tests' processes are not pinned. Their real-time bounds are gated on the other
  # load each measures. (The same load unpinned, 2026-12-25, passed three clean runs and then
  # failed two bounds at 0.93-0.95 core of measured load: the live client missed 1 of 1810
  # steps, a reaction took three periods.)
  LOAD_CPU=$(( $(nproc) - 1 ))
  echo "[test] real-time ROS tests; their load: the offline tests of test/core (one process" \
    "on CPU $LOAD_CPU)" >&2
  CORE_LOG="$(mktemp)"
  set +e
  ALMEGA_TEST_DOMAINS=101-200 taskset -c "$LOAD_CPU" python -m pytest -q \
    -m "not ros or offline_stream" test/core "$@" >"$CORE_LOG" 2>&1 &
  CORE_PID=$!
  ALMEGA_TEST_DOMAINS=61-100 python -m pytest -q -m "ros and not offline_stream and realtime" \
    "$@" &
  RT_PID=$!
  wait -n -p FIRST "$CORE_PID" "$RT_PID"
  FIRST_RC=$?
  if [[ $FIRST == "$CORE_PID" ]]; then
    CORE_RC=$FIRST_RC
    echo "[test] the offline tests of test/core ended first: a spinning process takes over" >&2
    start_load "$LOAD_CPU"
    wait "$RT_PID"
    RT_RC=$?
    stop_load
  else
    RT_RC=$FIRST_RC
    wait "$CORE_PID"
    CORE_RC=$?
  fi
  set -e
  echo "[test] offline tests of test/core (one process, the real-time tests' load):" >&2
  cat "$CORE_LOG"
  rm -f "$CORE_LOG"
  if [[ $RT_RC != 0 || $CORE_RC != 0 ]]; then
    echo "[test] failed: real-time ROS tests exit $RT_RC, offline tests of test/core exit" \
      "$CORE_RC" >&2
    exit 1
  fi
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
