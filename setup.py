"""Build script of the almega_fto_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'almega_fto_ros'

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
    install_requires=['setuptools'],
    zip_safe=True,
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
