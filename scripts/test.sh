#!/usr/bin/env bash
# Run the whole test suite (and flake8) in the project's environment.
# Usage: scripts/test.sh [extra pytest arguments]
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
echo "[test] flake8" >&2
python -m flake8 almega_fto_ros test urdf setup.py
python -m pytest -q "$@"
