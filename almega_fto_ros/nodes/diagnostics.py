"""What a node reports: rejected inputs counted by reason, the deadline accounting of a
periodic loop, and the ``/diagnostics`` message with its levels."""

import time
from collections import Counter
from typing import Callable, Dict, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node


class Rejects:
    """Counts rejected inputs by reason and logs each input (``what``: a topic) at most once
    per second.

    The throttle is per input: rclpy's own ``throttle_duration_sec`` throttles per call site,
    so the rejects of one topic hid those of every other topic for their second (the reasons
    themselves may carry values, so a throttle per reason could flood the log).
    """

    #: Shortest time between two log lines of one reason [s].
    LOG_PERIOD = 1.0

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counts: Counter = Counter()
        self._logged: Dict[str, float] = {}

    def __call__(self, what: str, reason: str, key: str = '') -> None:
        """Count (under ``key``, by default the reason) and log one rejected input."""
        self.counts[f'{what}: {key or reason}'] += 1
        now = time.monotonic()
        if now - self._logged.get(what, float('-inf')) >= self.LOG_PERIOD:
            self._logged[what] = now
            self._node.get_logger().error(f'rejected {what}: {reason} '
                                          f'({sum(self.counts.values())} rejected so far)')

    @property
    def total(self) -> int:
        """Return the number of rejected inputs."""
        return sum(self.counts.values())


def diagnostics_message(node: Node, level: int, message: str,
                        values: Dict[str, object]) -> DiagnosticArray:
    """Build a DiagnosticArray with one status named after the node."""
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    status = DiagnosticStatus(level=bytes([level]), name=node.get_fully_qualified_name(),
                              message=message, hardware_id='almega_fto_ros')
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


class TickMonitor:
    """Deadline accounting of a periodic wall-clock loop (the real-time simulator's timer).

    Tick k's nominal start is the previous tick's nominal start plus one period. A tick that
    starts more than one period after its nominal start is an *overrun*: at least one period
    passed without a step (rcl's timer skips the periods it missed, so the simulation time
    stays exact and the wall-clock rate drops). After an overrun the nominal time is re-anchored
    on the late start, so one stall counts once, not for every later tick.

    Args:
        period: The loop period [s].
        clock: Monotonic clock [s] (injectable for tests).
    """

    period: float
    ticks: int
    overruns: int
    missed_periods: int
    max_lateness: float

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = float(period)
        self._clock = clock
        self._nominal: Optional[float] = None
        self.first: Optional[float] = None
        self.ticks = 0
        self.overruns = 0
        self.missed_periods = 0
        self.max_lateness = 0.0

    def tick(self) -> bool:
        """Record the start of one tick; return whether it was an overrun."""
        now = self._clock()
        self.ticks += 1
        if self._nominal is None:
            self._nominal = self.first = now
            return False
        self._nominal += self.period
        late = now - self._nominal
        self.max_lateness = max(self.max_lateness, late)
        if late > self.period:
            self.overruns += 1
            self.missed_periods += int(late // self.period)
            self._nominal = now
            return True
        return False

    @property
    def overrun_rate(self) -> float:
        """Return the fraction of ticks (after the first) that were overruns."""
        return self.overruns / (self.ticks - 1) if self.ticks > 1 else 0.0

    def wall_rate(self) -> float:
        """Return the ticks per second of wall-clock time since the first tick [Hz]."""
        if self.first is None or self.ticks < 2:
            return 0.0
        elapsed = self._clock() - self.first
        return (self.ticks - 1) / elapsed if elapsed > 0 else 0.0


OK, WARN, ERROR, STALE = (DiagnosticStatus.OK[0], DiagnosticStatus.WARN[0],
                          DiagnosticStatus.ERROR[0], DiagnosticStatus.STALE[0])
