"""Helpers for tests that start ROS processes: isolation, a collecting subscriber, cleanup.

Every test gets its own ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so
concurrent runs never see each other; every process a test starts is stopped in a finally.
"""

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The progress topic of a gated :class:`Collector`, and the ``--set`` that gates a lockstep
#: bringup run on it.
GATE_TOPIC = '/test_collector/progress'
GATE = f'almega_sim.lockstep_gates=[{GATE_TOPIC}]'
_counter = itertools.count()


#: Set (to 1) by the idle stage of ``scripts/test.sh --ci``: the machine runs nothing else,
#: and the tests that have an idle claim assert that they measured it idle.
IDLE_STAGE = 'ALMEGA_IDLE_STAGE'


def idle_stage() -> bool:
    """Return whether this run is the idle stage (:data:`IDLE_STAGE` set to 1)."""
    return os.environ.get(IDLE_STAGE, '') == '1'


#: Other load below which the machine counts as idle [cores] (the soak's and the wire
#: accuracy's idle claims: soak.IDLE_LOAD, bench/wire_accuracy.py).
IDLE_LOAD = 0.3
#: Other load up to which a ROS test's real-time bounds are the documented ones [cores]: CI
#: runs the ROS tests with one core kept busy (``scripts/test.sh --ci``), and they hold with
#: that; beyond it (two busy cores of a shared machine) the test asserts its loaded bound.
CI_LOAD = 1.3


def assert_idle(other_load: float, what: str) -> None:
    """In the idle stage, fail first, with a clear message, if the run was not idle:
    its idle claim cannot be checked on a machine that ran something else."""
    if idle_stage():
        assert other_load < IDLE_LOAD, (
            f'idle stage: other processes took {other_load:g} cores during {what} (idle means '
            f'< {IDLE_LOAD:g}): the machine is not idle, so the idle claim was not checked; '
            'run the idle stage with nothing else running')


class OtherLoad:
    """Measures the cores that processes outside a test took while it ran (a context
    manager): the machine's busy time (``accounting.machine_busy_s``: every process's CPU and
    the interrupts) minus this
    process's and its reaped children's CPU time (``os.times``: a bringup's nodes are in it
    once bringup is reaped, so leave the block after :func:`stop`), over the wall time.
    Processes that were not reaped by the end count as other load (so a bound is relaxed,
    never tightened, by a miscount)."""

    cores: float = float('nan')

    @staticmethod
    def _own() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def start(self) -> 'OtherLoad':
        """Start the measurement; return self."""
        from almega_fto_ros.bench.accounting import machine_busy_s
        self._busy = machine_busy_s
        self._t0, self._busy0, self._own0 = time.monotonic(), sum(machine_busy_s()), self._own()
        return self

    def stop(self) -> float:
        """End the measurement; return (and keep in :attr:`cores`) the other load [cores]."""
        window = max(time.monotonic() - self._t0, 1e-9)
        others = sum(self._busy()) - self._busy0 - (self._own() - self._own0)
        self.cores = round(max(others, 0.0) / window, 2)
        return self.cores

    def __enter__(self) -> 'OtherLoad':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def bound(self, documented, loaded):
        """Return ``documented`` if the other load was at most :data:`CI_LOAD` (or this is
        the idle stage), else ``loaded``."""
        return documented if idle_stage() or self.cores <= CI_LOAD else loaded


#: The domain ids of this pytest process, ``LOW-HIGH`` (default 1-200): ``scripts/test.sh
#: --ci`` gives its offline and ROS stages, which run at the same time, one half each.
DOMAINS = 'ALMEGA_TEST_DOMAINS'


def unique_domain() -> int:
    """Return a domain id (in :data:`DOMAINS`' range, 1..200 by default) unlikely to be shared
    with a concurrent test run.

    Under pytest-xdist each worker draws from its own share of the range, so two workers never
    share a domain; nor do two test processes given disjoint ranges.
    """
    low, high = (int(x) for x in os.environ.get(DOMAINS, '1-200').split('-'))
    workers = max(1, int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1')))
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:] or 0) % workers
    share = (high - low + 1) // workers
    return low + worker * share + (os.getpid() * 13 + next(_counter) * 7) % share


def ros_env(domain: int) -> Dict[str, str]:
    """Return an environment for child processes on ``domain``, localhost-only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env['ALMEGA_FTO_SHARE'] = str(ROOT)
    env['PYTHONUNBUFFERED'] = '1'
    # a process that crashes (a segfault in rcl or DDS) prints its Python threads' stacks into
    # its log (CI43, 2026-12-25: bringup ended with SIGSEGV after stopping its children, no
    # trace to read)
    env['PYTHONFAULTHANDLER'] = '1'
    return env


@contextlib.contextmanager
def in_process_ros_env(domain: int) -> Iterator[None]:
    """Give this process ``ROS_DOMAIN_ID=domain`` and localhost-only discovery while a ROS
    context and its node are created in it (rcl reads both then), and restore the environment
    afterwards (``pytest.MonkeyPatch``): no test leaves its domain to the next."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv('ROS_DOMAIN_ID', str(domain))
        patch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        yield


class Unfinished(subprocess.TimeoutExpired):
    """A started process did not end in time; its message ends with the tail of its log."""

    def __init__(self, cmd, timeout: float, log: Path) -> None:
        super().__init__(cmd, timeout)
        self.log = log

    def __str__(self) -> str:
        tail = self.log.read_text(errors='replace')[-4000:] if self.log.exists() else ''
        return f'{super().__str__()}; its log ({self.log}) ends:\n{tail}'


class Started(subprocess.Popen):
    """A process of :func:`start`: ``wait`` past its timeout raises :class:`Unfinished`
    (a :class:`subprocess.TimeoutExpired` that shows the log: a hung run says where)."""

    log: Path

    def wait(self, timeout: Optional[float] = None):
        try:
            return super().wait(timeout)
        except subprocess.TimeoutExpired:
            raise Unfinished(self.args, timeout, self.log) from None


def start(args: List[str], env: Dict[str, str], log: Path) -> subprocess.Popen:
    """Start ``python -m ...`` with output to ``log`` (own process group)."""
    fh = open(log, 'w')
    proc = Started([sys.executable] + args, env=env, stdout=fh, stderr=subprocess.STDOUT,
                   stdin=subprocess.DEVNULL, start_new_session=True)
    proc.log = Path(log)
    return proc


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> Optional[int]:
    """SIGINT the process group, then SIGKILL after ``timeout``; return the exit code."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        except ProcessLookupError:
            pass
    # children that outlived their parent (none expected) are killed with the group
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return proc.returncode


def start_paused_bringup(col: 'Collector', args: List[str], env: Dict[str, str],
                         log: Path) -> subprocess.Popen:
    """Start ``bringup ARGS`` with a paused real-time simulator that waits for the test's
    subscriber too (three subscribers), wait until ``col`` is matched, then start the run with
    ``/almega_sim/start``: the test sees the run from its first state. The process is stopped
    if any of that fails; else the caller stops it."""
    proc = start(['-m', 'almega_fto_ros.cli.bringup'] + args +
                 ['--no-status', '--set', 'almega_sim.wait_subscribers=3',
                  '--set', 'almega_sim.start_paused=true'], env, log)
    try:
        assert col.wait_matched(60.0), 'the test subscriber was not matched in 60 s'
        response = col.trigger('/almega_sim/start')
        assert response is not None and response.success, response
    except BaseException:
        stop(proc)
        raise
    return proc


def release_when_subscribed(col: 'Collector', wanted: Dict[str, Sequence[str]],
                            timeout: float = 120.0) -> None:
    """Wait until ``col``'s graph shows each node of ``wanted[topic]`` subscribed to that
    topic, then start a paused simulator with ``/almega_sim/start`` (a lockstep run is over in
    seconds: a subscriber that is not matched before the release misses its beginning). By the
    time a third process's graph shows a subscription its publisher has matched it
    (docs/ROS.md, "Start-up and duration"), and the simulator's ``start_settle`` follows."""
    end = time.monotonic() + timeout
    while True:
        missing = {topic: sorted(set(nodes) - {info.node_name for info in
                                               col.node.get_subscriptions_info_by_topic(topic)})
                   for topic, nodes in wanted.items()}
        missing = {topic: nodes for topic, nodes in missing.items() if nodes}
        if not missing:
            break
        assert time.monotonic() < end, f'not subscribed within {timeout} s: {missing}'
        time.sleep(0.05)
    response = col.trigger('/almega_sim/start')
    assert response is not None and response.success, response


class Collector:
    """An rclpy node in its own context that records messages of the given topics.

    Subscribes with reliable QoS (as ``ros2 topic echo`` does; deep history so a busy test
    machine does not drop). A deep reader history is not enough in lockstep: the publishers
    keep the last 100 messages, and a reader that falls further behind loses them. With
    ``progress_every`` the collector publishes ``/test_collector/progress`` (std_msgs/UInt64:
    the ``/joint_states`` messages received) every that many states; a lockstep simulator
    with ``lockstep_gates: [/test_collector/progress]`` then waits for it (:data:`GATE`).
    """

    def __init__(self, domain: int, topics: Dict[str, type], progress_every: int = 0,
                 delay: float = 0.0) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.rclpy = rclpy
        self.context = rclpy.Context()
        with in_process_ros_env(domain):
            rclpy.init(context=self.context)
            self.node = rclpy.create_node('test_collector', context=self.context)
        self.msgs: Dict[str, list] = defaultdict(list)
        #: Per topic, the arrival number of each message (one count over every topic): the
        #: order in which the collector received them.
        self.arrival: Dict[str, list] = defaultdict(list)
        self.arrivals = 0
        self.qos: Dict[str, object] = {}
        self.lock = threading.Lock()
        #: Notified with every message (its lock is :attr:`lock`): :meth:`wait_for` wakes on
        #: the arrival it waits for, not on a polling tick.
        self.arrived = threading.Condition(self.lock)
        profile = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
        self.subs = {}
        self.progress_every = progress_every
        self.delay = delay
        self.progress = None
        if progress_every:
            from std_msgs.msg import UInt64
            self.progress = self.node.create_publisher(UInt64, GATE_TOPIC, 10)
            self.progress_msg = UInt64()
        for topic, mtype in topics.items():
            self.subs[topic] = self.node.create_subscription(
                mtype, topic, lambda m, t=topic: self._on(t, m), profile)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001  (context shut down)
            pass

    def _on(self, topic: str, msg) -> None:
        if self.delay:
            time.sleep(self.delay)
        with self.lock:
            self.msgs[topic].append(msg)
            self.arrivals += 1
            self.arrival[topic].append(self.arrivals)
            count = len(self.msgs[topic])
            self.arrived.notify_all()
        if (self.progress is not None and topic == '/joint_states'
                and count % self.progress_every == 0):
            self.progress_msg.data = count
            self.progress.publish(self.progress_msg)

    def gate_matched(self) -> bool:
        """Return whether the simulator subscribes to this collector's progress."""
        return self.progress is None or self.progress.get_subscription_count() >= 1

    def wait_for(self, topic: str, count: int, timeout: float) -> bool:
        """Wait until ``count`` messages of ``topic`` arrived (woken by each arrival)."""
        with self.arrived:
            return self.arrived.wait_for(lambda: len(self.msgs[topic]) >= count, timeout)

    def prime(self, publish: Callable[[], None], topic: str, timeout: float,
              period: float = 0.25) -> int:
        """Call ``publish`` (one input to a node) until a message of ``topic`` (its answer)
        arrives, once per ``period`` [s] at most; return the count of ``topic`` then (0 when
        ``timeout`` [s] passed without an answer).

        :meth:`matched` sees this collector's subscriptions matched, not the node's publisher
        matched to them: DDS discovery runs each way on its own, and a reliable, volatile
        answer the node publishes before its side has matched is lost (seen on a loaded CI
        run, 2026-12-25). The first answer that arrives proves both sides matched.
        """
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            publish()
            with self.arrived:
                if self.arrived.wait_for(lambda: len(self.msgs[topic]) >= 1,
                                         min(period, max(end - time.monotonic(), 0.0))):
                    return len(self.msgs[topic])
        return 0

    def matched(self) -> bool:
        """Return whether every subscription has at least one matched publisher."""
        return all(sub.get_publisher_count() >= 1 for sub in self.subs.values())

    def wait_matched(self, timeout: float) -> bool:
        """Wait until :meth:`matched` (every subscription has a publisher)."""
        end = time.monotonic() + timeout
        while not self.matched():
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def trigger(self, service: str, timeout: float = 30.0):
        """Call the std_srvs/Trigger ``service``; return its response (None on timeout)."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            future = client.call_async(Trigger.Request())
            end = time.monotonic() + timeout
            while not future.done() and time.monotonic() < end:
                time.sleep(0.02)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Stop spinning, wait for the spin thread, and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def observer_on_description(domain: int, urdf: str, topics: Dict[str, type], log: Path,
                            params: List[Path] = ()) -> tuple:
    """Start ``fto_observer`` with only ``params`` files, the ``urdf`` published on
    ``/robot_description`` (transient-local, as robot_state_publisher does), and a collector of
    ``topics``; return (collector, its /joint_states publisher, the process)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from almega_fto_ros.nodes.qos import DESCRIPTION_QOS
    col = Collector(domain, topics)
    desc = col.node.create_publisher(String, '/robot_description', DESCRIPTION_QOS)
    desc.publish(String(data=urdf))
    pub = col.node.create_publisher(JointState, '/joint_states', 100)
    args = ['-m', 'almega_fto_ros.nodes.observer_node']
    if params:
        args.append('--ros-args')
        for path in params:
            args += ['--params-file', str(path)]
    return col, pub, start(args, ros_env(domain), log)
