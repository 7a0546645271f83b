"""Names and constants shared by the ROS benchmark's runs (no ROS import here).

The real-time configurations, the node names of ours and of the floor, the reference rate, and
:class:`BenchError`, which every kind of run turns into a failed row instead of an abort.
"""

from pathlib import Path

from ..core.params import REALTIME_RATE

#: Repository root (put on the ``PYTHONPATH`` of every started process).
ROOT = Path(__file__).resolve().parents[2]
#: Nanoseconds per second.
NS = 1_000_000_000
#: Real-time rate of the latency section and of the CPU-per-step comparison [Hz].
DEFAULT_RATE = float(REALTIME_RATE)
#: Real-time configurations: key -> (label, layout, record).
CONFIGS = {
    'processes': ('3 processes', 'processes', False),
    'recorder': ('3 processes + recorder', 'processes', True),
    'composed': ('composed (1 process)', 'composed', False),
}
#: Our node names (diagnostics status names) and the floor's.
OURS = {'sim': '/almega_sim', 'controller': '/effort_controller', 'observer': '/fto_observer'}
FLOOR = {'sim': '/floor_sim', 'controller': '/floor_relay', 'observer': '/floor_observer'}
#: Before a run, wait (up to the timeout) until other processes use less than this [cores].
QUIET_LOAD = 0.25
#: Pipeline drain after quiescing, before the final counters [s].
DRAIN = 1.5
#: rclpy log format of the started processes (the lockstep run parses its time stamps).
LOG_FORMAT = '[{severity}] [{time}] [{name}]: {message}'


class BenchError(RuntimeError):
    """A run could not be measured (it did not start, a process died, no counters)."""


def node_names(kind: str) -> dict:
    """Return the diagnostics status names of ``kind`` (``'ours'`` or ``'floor'``)."""
    return OURS if kind == 'ours' else FLOOR
