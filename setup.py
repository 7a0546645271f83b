"""Build script of the almega_fto_ros ament_python package.

The package is pure Python, plus one optional C++ extension, ``core/estimation/kernel/_kernel``:
the per-sample kernel of the momentum observers (model terms through Pinocchio's C++ library,
friction, GMO, momentum FTO, collision detector). It compiles against the headers and libraries the
``pin`` wheel ships (``cmeel.prefix``), Eigen's headers (``cmeel-eigen``) and pybind11, when they
are importable at build time; without them, or if the compiler fails, the package installs without
it and runs the Python reference (``core.estimation.kernel`` says which).
"""

import os
import sys
from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE = 'almega_fto_ros'


def kernel_extensions() -> list:
    """Return the kernel's Extension, or an empty list when its build inputs are missing."""
    if os.environ.get('ALMEGA_FTO_NO_KERNEL'):
        return []
    try:
        import pybind11
    except ImportError:
        print('almega_fto_ros: pybind11 not found, building without the compiled kernel',
              file=sys.stderr)
        return []
    prefix = next((os.path.join(p, 'cmeel.prefix') for p in sys.path
                   if os.path.isdir(os.path.join(p, 'cmeel.prefix', 'include', 'pinocchio'))),
                  None)
    if prefix is None or not os.path.isdir(os.path.join(prefix, 'include', 'eigen3')):
        print('almega_fto_ros: Pinocchio or Eigen headers (pin, cmeel-eigen) not found, '
              'building without the compiled kernel', file=sys.stderr)
        return []
    lib = os.path.join(prefix, 'lib')
    return [Extension(
        f'{PACKAGE}.core.estimation.kernel._kernel',
        [f'{PACKAGE}/core/estimation/kernel/kernel.cpp'],
        include_dirs=[pybind11.get_include(), os.path.join(prefix, 'include'),
                      os.path.join(prefix, 'include', 'eigen3')],
        # The compile definitions Pinocchio's exported CMake targets carry.
        define_macros=[('BOOST_MPL_LIMIT_LIST_SIZE', '30'), ('BOOST_MPL_LIMIT_VECTOR_SIZE', '30'),
                       ('BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS', None),
                       ('BOOST_FUSION_INVOKE_MAX_ARITY', '12'),
                       ('PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION', None)],
        library_dirs=[lib], libraries=['pinocchio_default', 'boost_serialization'],
        runtime_library_dirs=[lib],
        extra_compile_args=['-std=c++17', '-O2', '-g0', '-Wno-deprecated-declarations'],
        language='c++', optional=True)]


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
