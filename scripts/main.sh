#!/usr/bin/env bash
# The main job on the default configuration: the ROS 2 system (simulated Almega 16, effort
# controller, FTO observer) runs the paper's Table 1 scenario in lockstep for 10 s of
# simulated time while every topic is recorded to an MCAP bag; then the report prints the
# metrics from the bag and writes the figures.
# Usage: scripts/main.sh [extra bringup arguments, e.g. --scenario collision]
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
mkdir -p out
bag="out/run_$(date +%Y%m%d_%H%M%S).mcap"
python -m almega_fto_ros.cli.bringup --mode lockstep --scenario paper_table1 --record "$bag" "$@"
python -m almega_fto_ros.cli.report "$bag" --out out/report
echo
echo "bag:     $bag"
echo "figures: out/report/"
