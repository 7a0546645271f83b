"""setup.py's kernel build fails loudly where it cannot build, and says so where it does not try.

(The build against a Pinocchio found only through ``CMAKE_PREFIX_PATH``, the ``pin`` wheel's
prefix presented as a ROS install, is the colcon build of ``test_colcon.py``.)
"""

import os
import shutil
import subprocess
import sys

import pytest

from rostest import ROOT

pytest.importorskip('cmeel')
KERNEL = 'almega_fto_ros/core/estimation/kernel'


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ('CMAKE_PREFIX_PATH', 'AMENT_PREFIX_PATH', 'ALMEGA_FTO_NO_KERNEL')}
    env.update(extra)
    return env


def test_a_failing_build_stops_the_install_loudly(tmp_path):
    """Inputs present (the wheel's Pinocchio, pybind11, CMake), a kernel source that does not
    compile: setup.py exits non-zero, says that the kernel did not build and how to install
    without it on purpose."""
    src = tmp_path / 'src'
    shutil.copytree(ROOT / 'almega_fto_ros', src / 'almega_fto_ros',
                    ignore=shutil.ignore_patterns('__pycache__', '*.so'))
    for name in ('setup.py', 'setup.cfg', 'package.xml', 'README.md'):
        shutil.copy(ROOT / name, src / name)
    bindings = src / KERNEL / 'bindings.cpp'
    # a missing header is a fatal error: the compiler stops at once (an #error would let it
    # compile the rest of the file, Pinocchio's headers and all: a minute of CPU for nothing)
    bindings.write_text('#include "a_broken_kernel_source.hpp"\n' + bindings.read_text())
    # one compile at a time: bindings.cpp, the first, fails at once (with two, the next file
    # would compile to its end first, 13 s of CPU)
    out = subprocess.run([sys.executable, 'setup.py', 'build_ext', '--inplace', '--build-temp',
                          str(tmp_path / 'build')], cwd=src,
                         env=_env(CMAKE_BUILD_PARALLEL_LEVEL='1'), capture_output=True,
                         text=True, timeout=600)
    assert out.returncode != 0
    assert 'a_broken_kernel_source.hpp' in out.stdout + out.stderr
    assert 'the compiled kernel did not build' in out.stderr, out.stderr
    assert 'ALMEGA_FTO_NO_KERNEL=1' in out.stderr, out.stderr


def test_missing_build_inputs_are_said():
    """No Pinocchio CMake package on the prefix path (sys.path's not looked at): setup.py says
    so and configures the package without the kernel."""
    out = subprocess.run([sys.executable, 'setup.py', '--name'], cwd=ROOT,
                         env=_env(ALMEGA_FTO_KERNEL_NO_SYS_PATH='1'), capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == 'almega_fto_ros', out.stderr
    assert "Pinocchio's CMake package" in out.stderr, out.stderr
    assert 'building without the compiled kernel' in out.stderr, out.stderr
