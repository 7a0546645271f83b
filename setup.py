"""Build script of the almega_fto_ros ament_python package.

The package is pure Python, plus one C++ extension, ``core/estimation/kernel/_kernel``: the
per-sample kernel of the momentum observers (model terms through Pinocchio's C++ library,
friction, GMO, momentum FTO, collision detector). It is configured by CMake
(``core/estimation/kernel/CMakeLists.txt``) through Pinocchio's CMake package, found on
``CMAKE_PREFIX_PATH``: a ROS or system install, and the ``pin`` wheel's ``cmeel.prefix`` on
``sys.path`` (added here, unless ``ALMEGA_FTO_KERNEL_NO_SYS_PATH`` is set). The same path
serves ``pip install``, ``scripts/env.sh`` and ``colcon build``.

- Without the build inputs (CMake, pybind11's CMake package, Pinocchio's CMake package), the
  package installs without the kernel and says so: the Python reference runs
  (``core.estimation.kernel.describe`` says which).
- With them, a failing build fails the install, loudly (set ``ALMEGA_FTO_NO_KERNEL=1`` to
  install without the kernel on purpose).
- ``ALMEGA_FTO_KERNEL_BUILD_DIR`` names CMake's build directory (default: under setuptools'
  ``build_temp``); a build there that is up to date is reused.
"""

import os
import shutil
import subprocess
import sys
from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

PACKAGE = 'almega_fto_ros'
KERNEL = f'{PACKAGE}/core/estimation/kernel'
#: Where a prefix keeps Pinocchio's CMake package (pinocchioConfig.cmake).
PINOCCHIO_CONFIG = ('lib/cmake/pinocchio', 'lib64/cmake/pinocchio', 'share/pinocchio/cmake',
                    'lib/x86_64-linux-gnu/cmake/pinocchio',
                    'lib/aarch64-linux-gnu/cmake/pinocchio')
#: Where a prefix keeps pybind11's (pybind11.get_cmake_dir() is one itself).
PYBIND11_CONFIG = ('', 'share/cmake/pybind11', 'lib/cmake/pybind11', 'share/pybind11/cmake')


def _say(text: str) -> None:
    print(f'almega_fto_ros: {text}', file=sys.stderr)


def prefix_path() -> list:
    """Return the CMake prefixes to search: CMAKE_PREFIX_PATH, AMENT_PREFIX_PATH (ROS), and the
    cmeel.prefix of every sys.path entry (the pin wheel's), pybind11's own."""
    paths = []
    for var in ('CMAKE_PREFIX_PATH', 'AMENT_PREFIX_PATH'):
        paths += [p for p in os.environ.get(var, '').split(os.pathsep) if p]
    if not os.environ.get('ALMEGA_FTO_KERNEL_NO_SYS_PATH'):
        paths += [os.path.join(p, 'cmeel.prefix') for p in sys.path
                  if os.path.isdir(os.path.join(p, 'cmeel.prefix'))]
        try:
            import pybind11
            paths.append(pybind11.get_cmake_dir())
        except ImportError:
            pass
    return list(dict.fromkeys(paths))


def missing_inputs(paths: list) -> str:
    """Return what the kernel's build lacks ('' when CMake, pybind11 and Pinocchio's CMake
    package are all there)."""
    if shutil.which('cmake') is None:
        return 'cmake not found on PATH'
    if not any(os.path.isfile(os.path.join(p, d, 'pinocchioConfig.cmake'))
               for p in paths for d in PINOCCHIO_CONFIG):
        return f"Pinocchio's CMake package (pinocchioConfig.cmake) not found under {paths}"
    if not any(os.path.isfile(os.path.join(p, d, 'pybind11Config.cmake'))
               for p in paths + ['/usr', '/usr/local'] for d in PYBIND11_CONFIG):
        return f"pybind11's CMake package (pybind11Config.cmake) not found under {paths}"
    return ''


class CMakeBuild(build_ext):
    """Build the kernel with CMake (see the module docstring); a failure fails the install."""

    def build_extension(self, ext: Extension) -> None:
        target = Path(self.get_ext_fullpath(ext.name)).resolve()
        # ALMEGA_FTO_KERNEL_BUILD_DIR: a build directory that outlives this command (scripts/
        # env.sh builds there while pip installs the rest, and the install finds it built)
        build = Path(os.environ.get('ALMEGA_FTO_KERNEL_BUILD_DIR')
                     or Path(self.build_temp) / 'kernel').resolve()
        paths = prefix_path()
        configure = ['cmake', '-S', str(Path(KERNEL).resolve()), '-B', str(build),
                     '-DCMAKE_BUILD_TYPE=Release', f'-DCMAKE_PREFIX_PATH={";".join(paths)}',
                     f'-DPython_EXECUTABLE={sys.executable}']
        # The kernel's three files (observers, plant, bag read) compile side by side on up to
        # two cores (each compiler takes 2-3 GB with Pinocchio's headers); CMake's own
        # variable sets it otherwise.
        jobs = os.environ.get('CMAKE_BUILD_PARALLEL_LEVEL', str(min(os.cpu_count() or 1, 2)))
        try:
            subprocess.run(configure, check=True)
            subprocess.run(['cmake', '--build', str(build), '-j', jobs], check=True)
        except subprocess.CalledProcessError as exc:
            raise SystemExit(
                f'almega_fto_ros: the compiled kernel did not build ({exc}); its inputs are '
                f'there (CMake, pybind11, Pinocchio under {paths}). Fix the build, or set '
                'ALMEGA_FTO_NO_KERNEL=1 to install the Python reference only.') from None
        built = sorted(build.glob('_kernel*' + os.path.splitext(target.name)[1]))
        if not built:
            raise SystemExit(f'almega_fto_ros: CMake built no _kernel module in {build}')
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(built[0], target)


def kernel_extensions() -> list:
    """Return the kernel's Extension, or an empty list when it is not built (module
    docstring)."""
    if os.environ.get('ALMEGA_FTO_NO_KERNEL'):
        _say('ALMEGA_FTO_NO_KERNEL is set: building without the compiled kernel')
        return []
    missing = missing_inputs(prefix_path())
    if missing:
        _say(f'{missing}: building without the compiled kernel (the Python reference runs)')
        return []
    return [Extension(f'{PACKAGE}.core.estimation.kernel._kernel', sources=[])]


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/urdf', glob('urdf/*.urdf')),
        (f'share/{PACKAGE}/config', glob('config/*.yaml') + glob('config/*.json')),
        (f'share/{PACKAGE}/config/scenarios', glob('config/scenarios/*.yaml')),
    ],
    ext_modules=kernel_extensions(),
    cmdclass={'build_ext': CMakeBuild},
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='almega_fto_ros maintainers',
    maintainer_email='maintainers@almega-fto-ros.invalid',
    description='Finite-time disturbance observer (FTO) for the Almega 16 arm on ROS 2 Jazzy',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            f'almega_sim = {PACKAGE}.nodes.sim_node:main',
            f'effort_controller = {PACKAGE}.nodes.controller_node:main',
            f'fto_observer = {PACKAGE}.nodes.observer_node:main',
            f'mcap_recorder = {PACKAGE}.nodes.recorder_node:main',
            f'bringup = {PACKAGE}.cli.bringup:main',
            f'live = {PACKAGE}.nodes.live_node:main',
            # the tools, as verbs of one command (cli/main.py)
            f'almega-fto = {PACKAGE}.cli.main:main',
        ],
    },
)
