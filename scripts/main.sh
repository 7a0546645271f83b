#!/usr/bin/env bash
# The main job on the default configuration: the paper's Table 1 scenario, offline closed loop.
# Usage: scripts/main.sh [extra arguments for simulate]
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
python -m almega_fto_ros.cli.simulate --scenario paper_table1 --observers all \
  --out out/paper_table1.npz --plot out/figures "$@"
