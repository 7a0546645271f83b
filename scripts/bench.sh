#!/usr/bin/env bash
# The whole benchmark table (issue "Benchmarks"): observer update cost and offline closed loop,
# then the ROS pipeline against its floor, latency, lockstep, profile (about 40 min on 2 cores).
# Writes out/bench/bench.md and bench.json (and bench_ros.md/.json). Extra arguments go to
# `python -m almega_fto_ros.cli.bench` (e.g. --quick, --skip-ros, --out DIR).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
exec python -m almega_fto_ros.cli.bench --out out/bench "$@"
