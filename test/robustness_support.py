"""Helpers of the ROS robustness tests (test_robustness.py, test_load_and_shutdown.py): the
nodes' params files and commands, log and diagnostics waits."""

import re
import time
from pathlib import Path
from typing import Dict, List

import yaml

from almega_fto_ros.core.params import node_params

import soak
from rostest import ROOT, Collector

NS = 1_000_000_000
NAMES = ['joint_1', 'joint_2', 'joint_3']
CONFIG = [ROOT / 'config' / 'almega_fto.yaml',
          ROOT / 'config' / 'scenarios' / 'paper_table1.yaml']
#: The simulator's line once the controller answered its first state (real time: stepping).
FIRST_COMMAND = r'first command, [\d.]+ s after the first state: stepping'


def stamp_ns(msg) -> int:
    """Return a message's header stamp [ns]."""
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def params_file(tmp: Path, node: str, **overrides) -> Path:
    """Write ``node``'s merged parameters (system + paper scenario + overrides) to a file."""
    path = tmp / f'{node}_{len(list(tmp.glob("*.yaml")))}.yaml'
    path.write_text(yaml.safe_dump({node: {'ros__parameters': node_params(CONFIG, node,
                                                                          overrides)}}))
    return path


def node_cmd(module: str, params: Path) -> List[str]:
    """Return the ``python -m`` arguments of a node with one params file."""
    return ['-m', f'almega_fto_ros.nodes.{module}', '--ros-args', '--params-file', str(params)]


def bringup_cmd(*args: str) -> List[str]:
    """Return the ``python -m`` arguments of bringup."""
    return ['-m', 'almega_fto_ros.cli.bringup', *args]


def read(path: Path) -> str:
    """Return a log file's text."""
    return path.read_text(errors='replace') if path.exists() else ''


def wait_log(path: Path, pattern: str, timeout: float, proc=None, count: int = 1):
    """Wait until ``pattern`` (a regex) matched ``count`` times in the log; return the matches
    (empty on timeout or when ``proc`` exited first)."""
    end = time.monotonic() + timeout
    while True:
        found = list(re.finditer(pattern, read(path)))
        if len(found) >= count:
            return found
        if time.monotonic() > end or (proc is not None and proc.poll() is not None):
            return []
        time.sleep(0.05)


def diag_status(col: Collector, node: str):
    """Return the newest diagnostics status of ``node`` (None before the first)."""
    with col.lock:
        msgs = list(col.msgs['/diagnostics'])
    for msg in reversed(msgs):
        for status in msg.status:
            if status.name == node:
                return status
    return None


def level_of(status) -> int:
    """Return a DiagnosticStatus level as an int (rclpy gives bytes, mcap_ros2 an int)."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def values_of(status) -> Dict[str, str]:
    """Return a DiagnosticStatus's key-values."""
    return {kv.key: kv.value for kv in status.values} if status is not None else {}


def wait_status(col: Collector, node: str, predicate, timeout: float = 6.0):
    """Wait until the node's newest status satisfies ``predicate(status)``; return it (or the
    last one seen)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        status = diag_status(col, node)
        if status is not None and predicate(status):
            return status
        time.sleep(0.05)
    return diag_status(col, node)


def alive(pid: int) -> bool:
    """Return whether a process exists and is not a zombie."""
    return soak.alive(pid)


def wait_matched(condition, timeout: float, what: str) -> None:
    """Wait until ``condition()``; fail with ``what`` on timeout."""
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, what
        time.sleep(0.05)
