"""Runtime dependencies: package.xml declares each one, the nodes import only what they use.

A ROS user installs what package.xml declares (rosdep) and runs ``ros2 run almega_fto_ros
<node>``: every third-party module the package imports must map to a declared key, and the
nodes must start without the optional packages of the offline tools and the live view
(mcap-ros2-support's ``mcap_ros2``, ``foxglove``). Here those are made unimportable by a
``sitecustomize`` on PYTHONPATH that refuses them, which is what their absence looks like to
the importer.
"""

import ast
import importlib
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET

import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rostest import Collector, ROOT, ros_env, start, stop, unique_domain

PACKAGE = ROOT / 'almega_fto_ros'
#: Top-level module -> the package.xml key that provides it.
PROVIDER = {
    'rclpy': 'rclpy', 'builtin_interfaces': 'builtin_interfaces', 'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs', 'sensor_msgs': 'sensor_msgs', 'geometry_msgs': 'geometry_msgs',
    'diagnostic_msgs': 'diagnostic_msgs', 'rosgraph_msgs': 'rosgraph_msgs',
    'rcl_interfaces': 'rcl_interfaces', 'ament_index_python': 'ament_index_python',
    'pinocchio': 'pinocchio', 'numpy': 'python3-numpy', 'yaml': 'python3-yaml',
    'scipy': 'python3-scipy', 'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm',
    'mcap': 'python3-mcap-pip', 'mcap_ros2': 'python3-mcap-ros2-support-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
    'zstandard': 'python3-mcap-pip',  # mcap's own dependencies: a damaged chunk's error,
    'lz4': 'python3-mcap-pip',        # and the chunk decompression of our bag reader
}
#: Imported only by the benchmarks and the tests' helpers, never by a command users run.
NOT_RUNTIME = {'websockets', 'rosbags'}
OPTIONAL = ('mcap_ros2', 'foxglove')
NODES = ('sim_node', 'controller_node', 'observer_node', 'recorder_node', 'live_node')
BLOCKER = textwrap.dedent('''\
    import sys


    class _Refuse:
        """Refuse the optional packages, as a site without them would."""

        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in {blocked!r}:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
            return None


    sys.meta_path.insert(0, _Refuse())
''')


def third_party_imports() -> dict:
    """Return top-level module -> the package files that import it (absolute imports only)."""
    stdlib = set(sys.stdlib_module_names)
    found: dict = {}
    for path in PACKAGE.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in stdlib and top != 'almega_fto_ros':
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def declared() -> set:
    """Return the keys package.xml declares as run dependencies."""
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {e.text.strip() for tag in ('exec_depend', 'depend') for e in root.iter(tag)}


#: package.xml's test dependencies -> the module each provides (and scripts/test.sh runs).
TEST_TOOLS = {'python3-pytest': 'pytest', 'python3-flake8': 'flake8'}


def test_declared_test_tools_are_the_ones_the_tests_run() -> None:
    """package.xml's test dependencies are exactly the tools scripts/test.sh runs, each
    importable here (a declared linter that no test runs cannot come back unnoticed)."""
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert {e.text.strip() for e in root.iter('test_depend')} == set(TEST_TOOLS)
    script = (ROOT / 'scripts' / 'test.sh').read_text()
    for module in TEST_TOOLS.values():
        importlib.import_module(module)
        assert f'python -m {module} ' in script, module


@pytest.fixture
def blocked_env(tmp_path):
    """A child environment in which the optional packages cannot be imported."""
    site = tmp_path / 'site'
    site.mkdir()
    (site / 'sitecustomize.py').write_text(BLOCKER.format(blocked=set(OPTIONAL)))

    def make(domain: int) -> dict:
        env = ros_env(domain)
        env['PYTHONPATH'] = str(site) + ':' + env['PYTHONPATH']
        return env
    return make


def test_package_xml_declares_every_imported_package() -> None:
    """Each third-party module of the package maps to a key package.xml declares."""
    imports = third_party_imports()
    unknown = {m: sorted(f) for m, f in imports.items()
               if m not in PROVIDER and m not in NOT_RUNTIME}
    assert not unknown, f'no package.xml key known for {unknown}'
    keys = declared()
    missing = {m: PROVIDER[m] for m in imports if m in PROVIDER and PROVIDER[m] not in keys}
    assert not missing, f'package.xml lacks {missing}'
    for name in NOT_RUNTIME & set(imports):
        assert all(f.startswith('almega_fto_ros/bench/') for f in imports[name]), \
            (name, imports[name])


def test_blocker_refuses_the_optional_packages(blocked_env) -> None:
    """The blocked environment really lacks mcap_ros2 (the other tests' premise)."""
    out = subprocess.run([sys.executable, '-c', 'import mcap_ros2'], env=blocked_env(1),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "No module named 'mcap_ros2'" in out.stderr, out.stderr


@pytest.mark.parametrize('node', NODES)
def test_node_module_imports_without_the_optional_packages(node, blocked_env) -> None:
    """Importing a node pulls in neither the bag reader's nor the live view's packages."""
    code = (f'import sys, almega_fto_ros.nodes.{node}; '
            f'print(sorted(m for m in {OPTIONAL!r} + ("tqdm", "scipy", "matplotlib") '
            'if m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], env=blocked_env(1),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == '[]', out.stdout


@pytest.mark.ros
def test_nodes_run_without_the_optional_packages(tmp_path, blocked_env) -> None:
    """almega_sim, effort_controller and fto_observer started as ``ros2 run`` starts them, in
    an environment without mcap_ros2 and foxglove: states, commands and estimates flow."""
    domain = unique_domain()
    col = Collector(domain, {'/fto_observer/external_joint_torques': JointState,
                             '/effort_controller/commands': Float64MultiArray})
    logs = {m: tmp_path / f'{m}.log' for m in ('controller_node', 'observer_node', 'sim_node')}
    procs = {}
    try:
        for module in logs:
            procs[module] = start(['-m', f'almega_fto_ros.nodes.{module}'],
                                  blocked_env(domain), logs[module])
        wanted = ('/fto_observer/external_joint_torques', '/effort_controller/commands')
        end = time.monotonic() + 180.0
        while min(len(col.msgs[t]) for t in wanted) < 250:
            dead = [m for m, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() > end:
                raise AssertionError(f'exited: {dead}; received '
                                     f'{[len(col.msgs[t]) for t in wanted]} of 250; '
                                     + str({m: log.read_text()[-2000:]
                                            for m, log in logs.items()}))
            time.sleep(0.05)
    finally:  # the simulator first: without its controller the arm would fall (watchdog)
        for proc in reversed(list(procs.values())):
            stop(proc)
        col.close()
    for module, log in logs.items():
        assert 'ModuleNotFoundError' not in log.read_text(), (module, log.read_text()[-2000:])
