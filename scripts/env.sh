#!/usr/bin/env bash
# Create (first use) or reuse the project's virtual environment in .venv and activate it.
# Sourced by scripts/main.sh and scripts/test.sh. Installs requirements.txt and the package
# itself, editable (its commands on the venv's PATH, the tree's code and files seen as they
# change); re-installs both when requirements.txt, setup.py, setup.cfg or package.xml change.
# A new terminal needs only `source .venv/bin/activate` afterwards.
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
# The set-up in a subshell with its own strict options: a failed step stops it, and a shell
# that sources this file keeps its options (an interactive one is not closed by an error)
_almega_env_setup() (
set -euo pipefail
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
stamp="$VENV/.requirements.sha256"
want="$(cd "$ROOT" && cat requirements.txt setup.py setup.cfg package.xml \
  almega_fto_ros/core/estimation/kernel/CMakeLists.txt \
  almega_fto_ros/core/estimation/kernel/*.cpp almega_fto_ros/core/estimation/kernel/*.hpp \
  almega_fto_ros/core/estimation/kernel/include/almega_fto/*.hpp | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "[env] setting up $VENV (first use, or requirements or setup changed)" >&2
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip >&2
  # The compiled kernel builds (CMake, Pinocchio's CMake package) against pin, cmeel-eigen,
  # cmeel-urdfdom-headers and pybind11 (56 s of CPU, about 30 s on two cores): those first, at
  # requirements.txt's versions (and setuptools, which a venv of Python 3.12 lacks), then the
  # kernel in the background while pip installs the rest (mostly one core: the set-up took
  # 81 s one after the other). The install below finds the build up to date. A failed build
  # stops here, its log printed. --no-compile: pip byte-compiles in one process (about 16 s);
  # compileall below does it on two jobs, beside the kernel's compile
  "$VENV/bin/python" -m pip install --quiet --no-compile $(grep -E \
    '^(pin|cmeel-eigen|cmeel-urdfdom-headers|pybind11|wheel|numpy)==' "$ROOT/requirements.txt" \
    | cut -d' ' -f1) setuptools >&2
  export ALMEGA_FTO_KERNEL_BUILD_DIR="$VENV/kernel-build"
  (cd "$ROOT" && "$VENV/bin/python" setup.py --quiet build_ext --inplace) \
    >"$VENV/kernel-build.log" 2>&1 &
  kernel=$!
  # (both end before either's failure stops the set-up: no build left running)
  pip_rc=0
  "$VENV/bin/python" -m pip install --quiet --no-compile -r "$ROOT/requirements.txt" >&2 \
    || pip_rc=$?
  # Byte-compiled once, beside the compile, every installed module and the package's: this
  # environment may forbid writing .pyc files (PYTHONDONTWRITEBYTECODE, set where this was
  # measured), and then every Python process the tests start compiled the sources it imports
  # again (fto_observer's imports: 1.0 s of CPU, 0.4 s compiled; compileall: 24 s of CPU on
  # two jobs; 2026-12-25). A file that does not compile (a package's templates) is skipped.
  if [ "$pip_rc" = 0 ]; then
    "$VENV/bin/python" -m compileall -qq -j 2 "$("$VENV/bin/python" -c \
      'import sysconfig; print(sysconfig.get_paths()["purelib"])')" "$ROOT/almega_fto_ros" \
      >/dev/null 2>&1 || true
  fi
  kernel_rc=0
  wait "$kernel" || kernel_rc=$?
  [ "$pip_rc" = 0 ] || exit "$pip_rc"
  if [ "$kernel_rc" != 0 ]; then
    cat "$VENV/kernel-build.log" >&2
    echo "[env] the compiled kernel did not build (above)" >&2
    exit 1
  fi
  # no build isolation: the package against the venv's setuptools, pin and pybind11; the
  # kernel's CMake build is the one above
  "$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e "$ROOT" >&2
  echo "$want" > "$stamp"
fi
)
# called as a plain command: in an if or with || the subshell's set -e would be ignored
_almega_env_setup
_almega_env_rc=$?
unset -f _almega_env_setup
if [ "$_almega_env_rc" != 0 ]; then
  echo "[env] the set-up of $VENV failed (above)" >&2
  return 1 2>/dev/null || exit 1
fi
unset _almega_env_rc
# shellcheck disable=SC1091
source "$VENV/bin/activate"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export ALMEGA_FTO_SHARE="$ROOT"
export MPLBACKEND=Agg
cd "$ROOT"
