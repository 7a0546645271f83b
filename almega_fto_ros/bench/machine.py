"""The machine and the software versions a benchmark ran on (the header of every table)."""

import os
import platform
import time
from pathlib import Path
from typing import Dict

import numpy as np
import pinocchio as pin


def timer_overhead_ns(count: int = 2000) -> float:
    """Return the median cost of one ``perf_counter_ns`` pair [ns] (never subtracted).

    Args:
        count: Number of pairs timed.
    """
    clock = time.perf_counter_ns
    samples = []
    for _ in range(count):
        t0 = clock()
        samples.append(clock() - t0)
    return float(np.median(samples))


def machine_info() -> Dict[str, object]:
    """Return the machine and software versions the numbers were measured on.

    Keys: ``cores``, ``cpu`` (the first ``model name`` of ``/proc/cpuinfo``), ``python``,
    ``numpy``, ``pinocchio``, ``platform``, ``timer_overhead_ns`` [ns], ``date``.
    """
    cpu = 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {
        'cores': os.cpu_count(),
        'cpu': cpu,
        'python': platform.python_version(),
        'numpy': np.__version__,
        'pinocchio': pin.__version__,
        'platform': platform.platform(),
        'timer_overhead_ns': timer_overhead_ns(),
        'date': time.strftime('%Y-%m-%d %H:%M:%S %z'),
    }


def ros_machine_info() -> Dict[str, object]:
    """Return :func:`machine_info` plus the ROS side and the load when the run started.

    Extra keys: ``rclpy`` (version of the ``ros-rclpy`` distribution, ``unknown`` without its
    metadata), ``rmw`` (``RMW_IMPLEMENTATION``), ``loadavg_start`` (1-minute load average).
    """
    info = machine_info()
    try:
        from importlib.metadata import version
        info['rclpy'] = version('ros-rclpy')
    except Exception:  # noqa: BLE001  (a ROS install without the pip metadata)
        info['rclpy'] = 'unknown'
    info['rmw'] = os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)')
    info['loadavg_start'] = os.getloadavg()[0]
    return info
