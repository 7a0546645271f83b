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
#: Runs the installed kernel: compiled, from the install space, equal to the Python GMO.
KERNEL_CHECK = """
import sys
import numpy as np
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.observers import GMO, make_observer
assert kernel.available() and kernel.__file__.startswith(sys.argv[1]), kernel.__file__
model = RobotModel.from_name('almega16')
cc, py = make_observer('gmo', model.copy(), K0=50.0), GMO(model.copy(), K0=50.0)
assert type(cc) is kernel.CompiledGMO
rng = np.random.default_rng(0)
for k in range(50):
    q, v, tau = rng.standard_normal((3, model.n))
    a, b = py.update(q, v, tau, 1e-3), cc.update(q, v, tau, 1e-3)
    assert np.allclose(a, b, rtol=1e-12, atol=1e-10), (a, b)
print('ok', kernel.describe())
"""


def ros_style_prefix(root: Path) -> Path:
    """Present the ``pin`` wheel's prefix (Pinocchio, its CMake package and dependencies) as a
    ROS install, ``root/opt/ros/jazzy``; return it."""
    cmeel = pytest.importorskip('cmeel')
    wheel = Path(cmeel.__file__).resolve().parents[1] / 'cmeel.prefix'
    ros = root / 'opt' / 'ros' / 'jazzy'
    ros.mkdir(parents=True)
    for part in ('include', 'lib', 'share'):
        (ros / part).symlink_to(wheel / part)
    return ros


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """colcon build into a temporary directory, as on a ROS machine: Pinocchio found only
    through CMAKE_PREFIX_PATH (the wheel's prefix as /opt/ros/jazzy; setup.py's look at
    sys.path disabled, ALMEGA_FTO_KERNEL_NO_SYS_PATH); return the install base."""
    if not COLCON.exists():
        pytest.skip(f'colcon not installed next to {sys.executable}')
    pybind11 = pytest.importorskip('pybind11')
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / 'almega_fto_ros'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.git', '.venv', 'out', 'build', 'install', 'log', '__pycache__', '*.egg-info',
        '*.so'))  # the kernel is compiled by colcon, not copied from an editable install
    env = {k: v for k, v in os.environ.items() if k not in ('ALMEGA_FTO_NO_KERNEL',)}
    env['CMAKE_PREFIX_PATH'] = os.pathsep.join([str(ros_style_prefix(tmp)),
                                                pybind11.get_cmake_dir()])
    env['ALMEGA_FTO_KERNEL_NO_SYS_PATH'] = '1'
    proc = subprocess.run([str(COLCON), '--log-base', str(tmp / 'log'), 'build',
                           '--base-paths', str(tmp / 'src'), '--build-base', str(tmp / 'build'),
                           '--install-base', str(tmp / 'install')],
                          cwd=tmp, env=env, capture_output=True, text=True, timeout=1800)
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
    """colcon compiles the kernel (core/estimation/kernel/, through setup.py's CMake step, as
    pip install does) into the install space against the Pinocchio CMake found on
    CMAKE_PREFIX_PATH (the ROS-style prefix), and the installed package runs it (what the
    observer node logs at start) with the Python reference's figures."""
    caches = [p for p in (install.parent / 'build').rglob('CMakeCache.txt')
              if p.parent.name == 'kernel']
    assert len(caches) == 1, caches
    found = [line for line in caches[0].read_text().splitlines()
             if line.startswith('pinocchio_DIR:')]
    assert found and str(install.parent / 'opt' / 'ros' / 'jazzy') in found[0], found
    out = run_installed(install, [sys.executable, '-c', KERNEL_CHECK, str(install)])
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('ok compiled kernel'), out.stdout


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
