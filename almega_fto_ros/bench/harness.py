"""The harness of every ROS benchmark run: this tool's node on the run's domain, and the
cleanup of a run, once.

:class:`Harness` is an rclpy node in its own context, spinning in a thread: it keeps every
``/diagnostics`` status it receives (:class:`Record`, with a CPU snapshot taken as the
simulator's arrives) and, as the latency probe, the DDS time stamps of the state, the estimate
and the relay output. :func:`measured_run` is the life of one run: a temporary working
directory, the environment of the run's domain, the harness; on leaving it every started
process group is killed and the harness closed (Ctrl-C and SIGTERM included), a
:class:`~almega_fto_ros.bench.common.BenchError` becomes a failed row, and the logs of a
failed run can be kept.
"""

import math
import os
import struct
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Type

from .common import NS, BenchError
from .processes import KEEP_LOGS, Proc, child_env, keep_logs


class Record:
    """One diagnostics status of one node, with the CPU snapshot taken when it arrived."""

    __slots__ = ('recv', 'stamp', 'values', 'cpu')

    def __init__(self, recv: float, stamp: int, values: Dict[str, str],
                 cpu: Optional[dict]) -> None:
        self.recv, self.stamp, self.values, self.cpu = recv, stamp, values, cpu

    def num(self, key: str) -> float:
        """Return value ``key`` as a number (NaN if absent)."""
        try:
            return float(self.values[key])
        except (KeyError, ValueError):
            return math.nan


class Harness:
    """rclpy node of this tool in its own context on the run's domain.

    Subscribes ``/diagnostics`` (and, as the latency probe, the state, the estimate and the
    relay output raw with message info); spins in a thread.

    Args:
        domain: ROS domain id.
        sim_name: Status name of the simulator (its records get a CPU snapshot).
        probe: Subscribe the latency probe's topics.
        priority: SCHED_FIFO priority of the spin thread (0: the normal policy).
    """

    def __init__(self, domain: int, sim_name: str, probe: bool = False,
                 priority: int = 0) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('bench_ros_harness', context=self.context)
        self.sim_name = sim_name
        self.lock = threading.Lock()
        self.records: Dict[str, List[Record]] = {}
        self.snapshot: Optional[Callable[[], dict]] = None
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, deep)
        self.samples: Dict[str, Dict[int, Tuple[int, int]]] = {}
        if probe:
            from .floor_nodes import RELAYED_TOPIC
            for topic in ('/joint_states', '/fto_observer/external_joint_torques',
                          RELAYED_TOPIC):
                self.samples[topic] = {}
                self.node.create_subscription(JointState, topic, self._probe(topic), deep,
                                              raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.priority = priority
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        if self.priority > 0:
            # This thread only (Linux): the diagnostics and their CPU snapshots are handled
            # without waiting behind the processes under test.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (AttributeError, OSError):
                pass
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001  (context shut down)
            pass

    def _on_diag(self, msg) -> None:
        recv = time.monotonic()
        stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            cpu = None
            if status.name == self.sim_name and self.snapshot is not None:
                cpu = self.snapshot()
            with self.lock:
                self.records.setdefault(status.name, []).append(
                    Record(recv, stamp, values, cpu))

    def _probe(self, topic: str) -> Callable[[bytes, dict], None]:
        store = self.samples[topic]
        unpack = struct.Struct('<iI').unpack_from

        def on_message(data: bytes, info: dict) -> None:
            sec, nsec = unpack(data, 4)  # CDR: 4-byte encapsulation, then header.stamp
            store[sec * NS + nsec] = (info['source_timestamp'], info['received_timestamp'],
                                      time.monotonic())
        return on_message

    def of(self, name: str) -> List[Record]:
        """Return a copy of the records of node ``name``."""
        with self.lock:
            return list(self.records.get(name, ()))

    def wait_record(self, name: str, predicate: Callable[[Record], bool], timeout: float,
                    procs: Sequence[Proc] = (), what: str = '') -> Record:
        """Wait for a record of ``name`` that satisfies ``predicate``.

        Raises:
            BenchError: On timeout, or when one of ``procs`` exits meanwhile.
        """
        end = time.monotonic() + timeout
        seen = 0
        while True:
            recs = self.of(name)
            for rec in recs[seen:]:
                if predicate(rec):
                    return rec
            seen = len(recs)
            dead = [p for p in procs if not p.alive()]
            if dead:
                raise BenchError(f'{dead[0].name} exited with {dead[0].popen.returncode} '
                                 f'while waiting for {what or name}: '
                                 + dead[0].text()[-600:].replace('\n', ' | '))
            if time.monotonic() > end:
                last = f'{time.monotonic() - recs[-1].recv:.1f} s ago' if recs else 'never'
                raise BenchError(f'timeout after {timeout:g} s waiting for {what or name} '
                                 f'({len(recs)} messages from it, the last {last})')
            time.sleep(0.02)

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


class Run:
    """What one measured run started: working directory, environment, harness, processes.

    Args:
        workdir: The run's temporary directory (params files, logs, the probe's ticks).
        env: Environment of the run's processes (:func:`child_env` of its domain).
        harness: The run's harness node.
    """

    def __init__(self, workdir: Path, env: Dict[str, str], harness: Harness) -> None:
        self.workdir, self.env, self.harness = workdir, env, harness
        #: The processes under test, in start order (killed first on exit).
        self.procs: List[Proc] = []
        #: Measuring processes (the stall probe), killed after them.
        self.instruments: List[Proc] = []


@contextmanager
def measured_run(row: Dict[str, object], prefix: str, domain: int, sim_name: str, *,
                 probe: bool = False, priority: int = 0, ok_key: str = 'ok',
                 errors: Tuple[Type[BaseException], ...] = (BenchError,),
                 keep_logs_as: Optional[str] = None) -> Iterator[Run]:
    """Run the body in a fresh working directory with a harness on ``domain``; clean up once.

    On leaving, however the body ends: every process of ``run.procs`` and then of
    ``run.instruments`` is stopped by its process group (:meth:`Proc.kill_group`), the
    harness is closed, and, if ``keep_logs_as`` is given, the run failed (``row[ok_key]``
    not true) and a logs directory is set, the run's logs are copied there. One of
    ``errors`` raised by the body is not propagated: it sets ``row[ok_key] = False`` and
    ``row['reason']`` (its first 400 characters).

    Args:
        row: The run's result row (updated on an error).
        prefix: Prefix of the temporary directory.
        domain: ROS domain id of the run.
        sim_name: Status name of the simulator (its records get the CPU snapshot).
        probe: Subscribe the latency probe's topics.
        priority: SCHED_FIFO priority of the harness's spin thread (0: normal).
        ok_key: The row's success key (``'ok'``, or ``'passed'`` for a real-time run).
        errors: Exceptions that make a failed row.
        keep_logs_as: Name of the kept logs' directory (None: never keep).
    """
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        workdir = Path(tmp)
        env = child_env(domain)
        run = Run(workdir, env, Harness(domain, sim_name, probe=probe, priority=priority))
        try:
            yield run
        except errors as exc:
            row.update({ok_key: False, 'reason': str(exc)[:400]})
        finally:
            for p in run.procs + run.instruments:
                p.kill_group()
            run.harness.close()
            if keep_logs_as and not row.get(ok_key) and KEEP_LOGS.get('dir'):
                keep_logs(workdir, keep_logs_as)
