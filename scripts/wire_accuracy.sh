#!/usr/bin/env bash
# Issue 17's measurement: 20 real-time bringup runs of 10 s at 250 Hz and at 500 Hz; the
# estimate error on the wire of every run against twice the offline maximum at the same rate.
# Failed runs' bags and logs are kept in out/wire_accuracy. About 12 minutes on two cores.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
python -m almega_fto_ros.bench.wire_accuracy --runs "${RUNS:-20}" --rates 250 500 \
    --duration 10 --keep out/wire_accuracy "$@"
