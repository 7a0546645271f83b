"""Shared fixtures: test URDFs and models; the ``ros`` marker.

The tests mirror the package: ``core/``, ``recording/``, ``tools/`` (commands, the offline library,
the benchmarks), ``ros/``. Every test under ``ros/`` starts ROS processes and is marked ``ros`` by
its folder (``pytest -m ros`` runs them, ``-m "not ros"`` the offline rest; a test elsewhere that
starts a node carries the mark itself): CI runs the ROS tests with one core kept busy
(``scripts/test.sh --ci``). A test that bounds a wall-clock time is marked ``deadline('<the
requirement>')`` (test_structure.py refuses any other). A ROS test marked ``offline_stream``
(mostly offline work, no real-time bound) runs in CI's offline stream (``scripts/test.sh``).
A ROS test marked ``realtime`` (a system against the wall clock: its figures depend on the
load; every ``deadline`` test has the mark) runs in CI one at a time with one core kept busy,
the other ROS tests (lockstep, in-process, refused start-ups: load-proof by their events) on
two workers.

Under ``CI=true`` (CI's environment) a skipped test is a failure: every test's precondition
(root for the two-host test, the compiled kernel, colcon, ``check_urdf``, example-robot-data, the
venv) holds on CI's machine, so a skip there hides a missing install step or a broken set-up,
and the documented counts (docs/TESTING.md) have no skip.
"""

import os
from pathlib import Path

import pytest

from almega_fto_ros.core.dynamics.model import RobotModel

DATA = Path(__file__).resolve().parent / 'data'
ROOT = Path(__file__).resolve().parents[1]
#: The folder of the tests that start ROS processes (nodes, bringup, the recorder).
ROS_TESTS = Path(__file__).resolve().parent / 'ros'


def pytest_configure(config) -> None:
    config.addinivalue_line('markers', 'ros: the test starts ROS processes')
    config.addinivalue_line('markers', 'offline_stream: a ROS test that bounds nothing in real '
                            'time (it feeds its nodes itself, or runs them in lockstep) and is '
                            'mostly offline work: scripts/test.sh --ci runs it with the offline '
                            'tests, before the ROS tests')
    config.addinivalue_line('markers', 'deadline(requirement): the test asserts a wall-clock '
                            'bound that is a stated requirement of the system (the only '
                            'timed assertions allowed: test_structure.py)')
    config.addinivalue_line('markers', 'realtime: a ROS test whose figures depend on the '
                            "machine's load (a system running against the wall clock); "
                            'scripts/test.sh --ci runs these one at a time under load, the '
                            'other ROS tests on two workers. Every deadline test, and every '
                            'test of a real-time run fixture (REALTIME_FIXTURES), has it')


#: Module fixtures that are one real-time bringup run each: a test of one is ``realtime``.
REALTIME_FIXTURES = frozenset({'restart_run', 'soak_run'})


#: The test files that take longest [s, on two cores, measured 2026-12-25 in CI's stages with
#: ``--durations``], paths relative to ``test/``. CI's pytest-xdist stages (``scripts/test.sh
#: --ci``, ``--no-loadscope-reorder``) start them first, the longest first, so that none runs
#: alone at the end of its stage; the other files follow in their collection order. (xdist's
#: own order, the files with the most tests first, started the 100 s bench test last: the ROS
#: stage ended with 90 s at one core.) A wrong figure costs time, never a result.
LONG_FILES = {
    # the ROS stage (not real time)
    'tools/test_installed_package.py': 100, 'ros/test_reaction_ros.py': 85,
    'ros/test_ros_system.py': 55, 'ros/test_deployment.py': 50, 'ros/test_live.py': 40,
    'ros/test_contact_localization_ros.py': 36, 'ros/test_report.py': 35,
    'ros/test_ros_inputs.py': 35,
    # the offline stage
    'tools/test_colcon.py': 95, 'ros/test_first_hour.py': 90, 'core/test_pipeline.py': 25,
    'core/test_identification.py': 35, 'test_structure.py': 20,
}


def _long_first(items) -> None:
    """Order ``items`` by :data:`LONG_FILES`, the longest file first (a stable sort: a file's
    tests stay together and in their order)."""
    tests = Path(__file__).resolve().parent

    def seconds(item) -> float:
        path = Path(str(item.fspath)).resolve()
        return LONG_FILES.get(path.relative_to(tests).as_posix(), 0) \
            if tests in path.parents else 0
    items.sort(key=lambda item: -seconds(item))


def pytest_collection_modifyitems(config, items) -> None:
    _long_first(items)
    for item in items:
        if ROS_TESTS in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.ros)
        if item.get_closest_marker('deadline') is not None or \
                REALTIME_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.realtime)


def ci() -> bool:
    """Return whether this run is CI's (``CI=true``, as CI's environment sets it)."""
    return os.environ.get('CI', '').lower() == 'true'


def _fail_skip_in_ci(report) -> None:
    """Under ``CI=true``, turn a skipped report into a failed one naming the skip's reason."""
    if ci() and report.skipped and not hasattr(report, 'wasxfail'):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = 'failed'
        report.longrepr = (f'CI=true: this must run in CI, and it skipped: {reason} '
                           '(the set-up is missing something it needs)')


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test's skip under ``CI=true`` is a failure."""
    outcome = yield
    _fail_skip_in_ci(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    """A module's skip (``pytest.importorskip`` at import) under ``CI=true`` is a failure."""
    outcome = yield
    _fail_skip_in_ci(outcome.get_result())


@pytest.fixture
def planar2() -> RobotModel:
    """The two-link planar test arm (vertical plane, gravity acts)."""
    return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'])


@pytest.fixture(params=['planar2', 'almega16_3axis', 'almega16'])
def any_model(request) -> RobotModel:
    """Each model the package must handle: a foreign URDF, the 3-axis and 6-axis Almega."""
    if request.param == 'planar2':
        return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'])
    return RobotModel.from_name(request.param)
