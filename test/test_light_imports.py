"""A node imports what it runs, not the bag reader: the recording package's CDR decoder
(:mod:`almega_fto_ros.recording.cdr`, the nodes' JointState input) and the package's lazy
``__init__`` load neither :mod:`almega_fto_ros.recording.reader` nor mcap-ros2-support nor
tqdm; the bringup library's parameters (:mod:`almega_fto_ros.system.params`) read the nodes'
own parameters from the core schema, without rclpy.

Each import runs in a fresh interpreter, so what an earlier test imported does not hide a new
import.
"""

import json
import subprocess
import sys
from pathlib import Path
from typing import List

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Modules of the bag readers (offline tools only) that no node may load on import.
HEAVY = ('almega_fto_ros.recording.reader', 'almega_fto_ros.recording.messages',
         'almega_fto_ros.recording.samples', 'almega_fto_ros.recording.contents', 'mcap_ros2',
         'tqdm')
#: Every node module of the package (``nodes/*_node.py``), found on disk so a new one counts.
NODE_MODULES = sorted(f'almega_fto_ros.nodes.{path.stem}'
                      for path in (ROOT / 'almega_fto_ros' / 'nodes').glob('*_node.py'))


def loaded_after_import(module: str) -> List[str]:
    """Return the :data:`HEAVY` modules loaded by importing ``module`` in a fresh interpreter."""
    code = (f'import json, sys, {module}; '
            f'print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))')
    out = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_node_modules_are_found():
    """The five nodes are on the list (the glob did not come back empty)."""
    assert {m.rsplit('.', 1)[1] for m in NODE_MODULES} >= {
        'sim_node', 'controller_node', 'observer_node', 'recorder_node', 'live_node'}


@pytest.mark.parametrize('module', ['almega_fto_ros.recording',
                                    'almega_fto_ros.recording.cdr'])
def test_the_cdr_decoder_does_not_load_the_bag_reader(module):
    """The recording package and its CDR decoder import none of the bag reader's modules."""
    assert loaded_after_import(module) == []


@pytest.mark.parametrize('module', NODE_MODULES)
def test_a_node_module_does_not_load_the_bag_reader(module):
    """Importing a node loads neither the bag reader nor mcap-ros2-support nor tqdm."""
    assert loaded_after_import(module) == []


def test_the_bringup_parameters_do_not_load_rclpy():
    """The merged params file is built without rclpy and without the node modules."""
    code = ('import json, sys, almega_fto_ros.system.params; '
            'print(json.dumps(sorted(m for m in sys.modules if m == "rclpy" '
            'or m.startswith("almega_fto_ros.nodes"))))')
    out = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_check_sees_the_bag_reader():
    """The check itself works: importing the samples module loads the bag reader."""
    loaded = loaded_after_import('almega_fto_ros.recording.samples')
    assert 'almega_fto_ros.recording.reader' in loaded and 'tqdm' in loaded
