"""The package builds with colcon into install/ and every installed executable starts.

colcon-common-extensions and colcon-ros come from pip (requirements.txt). The installed
executables are run from the install space only (no source tree on PYTHONPATH).
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rostest import ROOT, unique_domain

COLCON = Path(sys.executable).parent / 'colcon'
EXECUTABLES = ['almega_sim', 'effort_controller', 'fto_observer', 'mcap_recorder', 'bringup',
               'live', 'almega-fto']
VERBS = ['report', 'compare', 'bench', 'replay', 'identify', 'excite', 'calibrate', 'tune']


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """colcon build into a temporary directory; return the install base."""
    if not COLCON.exists():
        pytest.skip(f'colcon not installed next to {sys.executable}')
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / 'almega_fto_ros'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.git', '.venv', 'out', 'build', 'install', 'log', '__pycache__', '*.egg-info',
        '*.so'))  # the kernel is compiled by colcon, not copied from an editable install
    proc = subprocess.run([str(COLCON), '--log-base', str(tmp / 'log'), 'build',
                           '--base-paths', str(tmp / 'src'), '--build-base', str(tmp / 'build'),
                           '--install-base', str(tmp / 'install')],
                          cwd=tmp, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp / 'install'


def run_installed(install: Path, args: list, timeout: float = 60.0):
    """Run a command with only the install space's setup sourced."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'ALMEGA_FTO_SHARE', 'AMENT_PREFIX_PATH')}
    env['ROS_DOMAIN_ID'] = str(unique_domain())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    script = f'source {install}/setup.bash && exec "$@"'
    return subprocess.run(['bash', '-c', script, 'run'] + args, env=env, cwd=install.parent,
                          capture_output=True, text=True, timeout=timeout)


def test_layout_of_the_install_space(install):
    """Executables in lib/almega_fto_ros (where ros2 run looks), the ament index marker,
    package.xml, URDFs and config in share/almega_fto_ros."""
    pkg = install / 'almega_fto_ros'
    for exe in EXECUTABLES:
        assert (pkg / 'lib' / 'almega_fto_ros' / exe).is_file(), exe
    assert (pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'almega_fto_ros').is_file()
    share = pkg / 'share' / 'almega_fto_ros'
    assert (share / 'package.xml').is_file()
    assert (share / 'urdf' / 'almega16.urdf').is_file()
    assert (share / 'config' / 'scenarios' / 'paper_table1.yaml').is_file()


def test_the_install_space_runs_the_compiled_kernel(install):
    """colcon compiles the kernel (core/estimation/kernel/kernel.cpp) into the install space,
    and the installed package runs it (what the observer node logs at start)."""
    out = run_installed(install, [sys.executable, '-c', 'from almega_fto_ros.core.estimation '
                                  'import kernel; print(kernel.describe(), kernel.__file__)'])
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('compiled kernel') and str(install) in out.stdout, out.stdout


def test_installed_tools_start(install):
    """The command-line tools run from the install space and find their share files."""
    lib = install / 'almega_fto_ros' / 'lib' / 'almega_fto_ros'
    tool = str(lib / 'almega-fto')
    out = run_installed(install, [tool, 'simulate', '--list'])
    assert out.returncode == 0 and 'paper_table1' in out.stdout, out.stderr
    out = run_installed(install, [tool, 'simulate', '--duration', '0.05'])
    assert out.returncode == 0 and 'tracking error' in out.stdout, out.stderr
    out = run_installed(install, [str(lib / 'bringup'), '--help'])
    assert out.returncode == 0 and 'usage' in out.stdout, out.stderr
    for verb in VERBS:
        out = run_installed(install, [tool, verb, '--help'])
        assert out.returncode == 0 and 'usage' in out.stdout, (verb, out.stderr)


@pytest.mark.parametrize('exe,param', [
    ('almega_sim', 'integrator:=rk45'), ('effort_controller', 'reference.type:=square'),
    ('fto_observer', 'observer:=kalman'), ('mcap_recorder', 'chunk_size:=-1')])
def test_installed_nodes_start_and_validate(install, exe, param):
    """Each node starts from the install space (loads the packaged URDF and config) and
    refuses an invalid parameter with exit status 2 and a message naming it."""
    lib = install / 'almega_fto_ros' / 'lib' / 'almega_fto_ros'
    out = run_installed(install, [str(lib / exe), '--ros-args', '-p', param])
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert param.split(':=')[0] in out.stdout + out.stderr
