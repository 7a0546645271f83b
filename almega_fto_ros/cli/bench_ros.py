"""``bench_ros``: rates, CPU, latency and lockstep throughput of the ROS 2 system, next to a floor.

Examples::

    python -m almega_fto_ros.cli.bench_ros                   # full run (~40 min), out/bench_ros/
    python -m almega_fto_ros.cli.bench_ros --quick --out /tmp/b   # smoke test (< 1 min)
    python -m almega_fto_ros.cli.bench_ros --sections realtime --rates 250,500 --window 10

Every ROS process gets a fresh ``ROS_DOMAIN_ID`` per run (201..232, away from the test suite)
and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, runs in its own process group and is stopped in
a ``finally`` (Ctrl-C and SIGTERM included). The machine is shared (other users' test suites
loaded it with 0.5-1.5 cores during the first attempts), so the processes under test, ours and
the floor alike, run at ``SCHED_FIFO`` priority ``--fifo`` (default 10, as a robot's control
processes would; ``chrt -f``) and ``--nice`` (default -10), and in the full run each run waits
up to 20 s for the other processes to use less than 0.25 core; a failed run is run once
more and the second run counts. No CPU affinity. What is measured (sections, ``--sections``):

1. **realtime**: for each configuration, the highest rate of ``--rates`` at which the
   simulator, the controller and the observer (``processes``: three processes, as
   ``bringup``; ``recorder``: plus ``mcap_recorder`` recording every topic as
   ``bringup --record`` does; ``composed``: the three in one process,
   :mod:`almega_fto_ros.bench.composed`) run for ``--window`` seconds *sustained*: zero lost
   messages and fewer than 2 % of the timer slots missed beyond those the machine alone
   missed (below); next to it the FLOOR in the same run of the tool
   (:mod:`almega_fto_ros.bench.floor_nodes`: the same graph of topics, types, QoS and
   processes with empty callbacks). Rates are tried in ascending order and each side stops at
   its first failure. Every node runs in a :mod:`~almega_fto_ros.bench.composed` container
   (one node per process in the ``processes`` layout: the same class on the same
   ``SingleThreadedExecutor`` as ``python -m almega_fto_ros.nodes.<node>``, plus the signals
   that give exact counters). Per run:

   - CPU per control step: the sum over the run's processes of ``utime + stime`` from
     ``/proc/<pid>/stat`` (10 ms ticks) over the window, divided by the steps in the window.
     The window runs from one simulator diagnostics message to the one ``--window`` seconds
     later; the CPU is read when each of them arrives, the steps are their ``steps`` values.
   - Missed slots: rcl skips the timer slots already past when a tick starts more than one
     period late, so ``rate * (stamp_end - stamp_start) - (steps_end - steps_start)`` from the
     simulator's diagnostics is the number of periods without a step (resolution one tick);
     ``overruns`` are the simulator's own count of ticks that started more than one period
     late (the issue's deadline figure, target < 0.1 %). The machine's share: a stall probe
     (:mod:`almega_fto_ros.bench.stall_probe`, a plain loop at SCHED_FIFO priority, no ROS)
     ticks at the same rate in the same window; on these VMs the host deschedules a vCPU for
     10-100 ms several times a second, so the probe alone misses 1-10 % of the slots and the
     issue's 0.1 % cannot be met by any process; the sustained criterion therefore counts the
     slots missed beyond the probe's (2 %: about 4 standard deviations of that difference on
     a 30 s window at 250 Hz, while a saturated pipeline misses 5-30 %).
   - Lost messages, exact: after the window every container is quiesced (SIGUSR1: timers
     cancelled, the simulator stops, messages in flight are processed), asked for its
     counters (SIGUSR2: every node publishes its ``/diagnostics`` status, while every process
     still runs), then stopped (SIGINT). Lost = (states published - observer updates) +
     (states published - controller states received) + (commands published - commands
     received by the simulator), plus, with the recorder, the difference between what was
     published and what the recorder wrote on every per-sample topic (its printed counts).
   - Other load: CPU used on the machine by processes outside the run during the window
     (``/proc/stat`` minus the run, the probe and this tool).

2. **latency**: real time at the default 250 Hz; the publish-to-publish latency from a
   ``/joint_states`` message to the ``/fto_observer/external_joint_torques`` message with the
   same stamp, next to a bare one-hop relay (``bench_relay``: JointState in, the same message
   out, its own process) in the same run. Method: a probe node in this tool subscribes raw to
   the three topics with the message info (rclpy 7.1 passes ``(msg, msg_info)`` to a
   two-argument callback) and takes the DDS ``source_timestamp`` (the writer's clock when the
   message was published) of each: latency = source_timestamp(output) -
   source_timestamp(state), independent of the probe's own delay. The delivery latency to the
   probe (``received_timestamp`` - source_timestamp(state)) is reported too.

3. **lockstep**: simulated seconds per wall second of ``bringup --mode lockstep`` on
   ``paper_table1`` at 1 kHz (and with ``--record``, the main job's configuration, and the
   composed container), from the simulator's ``first state published`` log line to its
   ``run complete`` line (start-up excluded; both carry the rclpy log time stamp), with the
   CPU per step of the node processes (not bringup's supervisor) sampled every 50 ms.

4. **profile** (full run only): ``cProfile`` of the composed container at 250 Hz
   (``ALMEGA_BENCH_PROFILE``, timer: the executor thread's CPU time): where the time goes
   (executor, taking messages, publishing, our numerics, our node code) and the functions with
   the largest own time. cProfile's per-call overhead inflates code made of many small Python
   calls (the executor) relative to C code, so read the shares as an upper bound for the
   executor.

Targets reported against (issue "Benchmarks"): CPU per step <= 1.3 x the floor's; sustained
rate >= 0.8 x the floor's; 1 kHz without recording if the floor sustains it; latency p99 <=
1.5 x the relay's. The results are written as ``bench_ros.md`` and ``bench_ros.json`` into
``--out``.

Exit status: 0 when the measurements ran (targets missed or not), 2 on a bad argument.
"""

import argparse
import json
import math
import os
import pstats
import re
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from . import bringup
from .bench import machine_info as _base_machine_info

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
CLK_TCK = os.sysconf('SC_CLK_TCK')
#: Rates tried by the full run [Hz], ascending.
RATES = (100.0, 200.0, 250.0, 300.0, 400.0, 500.0, 600.0, 750.0, 900.0, 1000.0)
QUICK_RATES = (250.0,)
#: Real-time rate of the latency section and of the CPU-per-step comparison [Hz].
DEFAULT_RATE = float(bringup.REALTIME_RATE)
SECTIONS = ('realtime', 'latency', 'lockstep', 'profile')
#: Real-time configurations: key -> (label, layout, record).
CONFIGS = {
    'processes': ('3 processes', 'processes', False),
    'recorder': ('3 processes + recorder', 'processes', True),
    'composed': ('composed (1 process)', 'composed', False),
}
#: Targets of the issue.
TARGET_CPU_RATIO = 1.3
TARGET_RATE_RATIO = 0.8
TARGET_LATENCY_RATIO = 1.5
MAX_MISSED_FRACTION = 1e-3
#: The search's deadline criterion: slots missed beyond those the machine alone missed
#: (stall probe, same window) [fraction of the slots]. See the module docstring for why the
#: issue's 0.1 % cannot be the criterion on this machine.
MAX_EXCESS_MISSED = 0.02
#: Before a run, wait (up to the timeout) until other processes use less than this [cores].
QUIET_LOAD = 0.25
#: Pipeline drain after quiescing, before the final counters [s].
DRAIN = 1.5
#: Our node names (diagnostics status names) and the floor's.
OURS = {'sim': '/almega_sim', 'controller': '/effort_controller', 'observer': '/fto_observer'}
FLOOR = {'sim': '/floor_sim', 'controller': '/floor_relay', 'observer': '/floor_observer'}
#: Per-sample topics and the counter that says how many messages each should carry.
RECORDED_EXPECTED = {
    '/joint_states': 'states', '/almega_sim/true_disturbance': 'states',
    '/effort_controller/commands': 'commands', '/fto_observer/external_torque': 'updates',
    '/fto_observer/external_joint_torques': 'updates', '/fto_observer/external_wrench': 'updates',
    '/fto_observer/collision': 'updates',
}
COMPLETE = re.compile(r'\[(\d+\.\d+)\] \[almega_sim\]: run complete: (\d+) steps, t = (\S+) s')
FIRST_STATE = re.compile(r'\[(\d+\.\d+)\] \[almega_sim\]: first state published')
COUNT_LINE = re.compile(r'^(/\S+): (\d+)$')
LOG_FORMAT = '[{severity}] [{time}] [{name}]: {message}'


class BenchError(RuntimeError):
    """A run could not be measured (it did not start, a process died, no counters)."""


# --- machine and processes --------------------------------------------------------------------


def machine_info() -> Dict[str, object]:
    """Return the machine, the software versions and the load when the run started."""
    info = _base_machine_info()
    try:
        from importlib.metadata import version
        info['rclpy'] = version('ros-rclpy')
    except Exception:  # noqa: BLE001  (a ROS install without the pip metadata)
        info['rclpy'] = 'unknown'
    info['rmw'] = os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)')
    info['loadavg_start'] = os.getloadavg()[0]
    return info


def proc_cpu_s(pid: int) -> Optional[float]:
    """Return utime + stime of process ``pid`` (all its threads) [s], None if it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def machine_busy_s() -> Tuple[float, float]:
    """Return the CPU time the whole machine spent since boot, all cores [s]: in processes
    (user + nice + system) and in interrupts (irq + softirq: the loopback network of DDS is
    partly there, charged to no process)."""
    with open('/proc/stat') as f:
        parts = f.readline().split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq = (int(x) for x in parts[:7])
    return (user + nice + system) / CLK_TCK, (irq + softirq) / CLK_TCK


def group_pids(pgid: int) -> List[int]:
    """Return the processes of process group ``pgid``."""
    pids = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                text = f.read()
        except OSError:
            continue
        if int(text[text.rindex(')') + 2:].split()[2]) == pgid:
            pids.append(int(entry))
    return pids


class Proc:
    """One started process (its own session and process group), output to a log file.

    Args:
        name: Label.
        cmd: Argument list (``python -m ...``).
        env: Environment.
        log: Output file (stdout and stderr).
        container: Whether it is a :mod:`~almega_fto_ros.bench.composed` container (which
            understands SIGUSR1 = quiesce).
    """

    def __init__(self, name: str, cmd: List[str], env: Dict[str, str], log: Path,
                 container: bool = True, under_test: bool = True) -> None:
        if under_test:
            cmd = SCHED['prefix'] + cmd
        self.name, self.cmd, self.log, self.container = name, cmd, log, container
        self._fh = open(log, 'w')
        self.popen = subprocess.Popen(cmd, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.popen.pid

    def alive(self) -> bool:
        """Return whether the process is still running."""
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process (not its group)."""
        if self.alive():
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> Optional[int]:
        """Wait up to ``timeout`` seconds; return the exit code or None."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill_group(self) -> None:
        """SIGINT the process group, SIGKILL it after a grace period, close the log."""
        if self.alive():
            try:
                os.killpg(self.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            if self.wait(5.0) is None:
                try:
                    os.killpg(self.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.popen.wait()
        try:
            os.killpg(self.pid, signal.SIGKILL)  # anything left in the group
        except (ProcessLookupError, PermissionError):
            pass
        self._fh.close()

    def text(self) -> str:
        """Return the log so far."""
        self._fh.flush()
        return self.log.read_text(errors='replace')


#: ``{'prefix': [...]}``: command prefix giving the processes under test their scheduling
#: (``chrt -f PRIO``; set by :func:`main`), and the stall probe's priority above it.
SCHED: Dict[str, object] = {'prefix': [], 'probe_priority': 10}


def fifo_prefix(priority: int) -> Tuple[List[str], str]:
    """Return the command prefix for SCHED_FIFO ``priority`` and a description.

    Returns ``([], reason)`` when ``priority`` is 0 or the real-time policy is not permitted
    (checked by running ``chrt -f PRIO true``).
    """
    if priority <= 0:
        return [], 'SCHED_OTHER'
    try:
        ok = subprocess.run(['chrt', '-f', str(priority), 'true'], capture_output=True,
                            timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if not ok:
        return [], f'SCHED_OTHER (SCHED_FIFO {priority} not permitted here)'
    return ['chrt', '-f', str(priority)], f'SCHED_FIFO {priority}'


class Domains:
    """Hands out a fresh ROS domain id per run (away from the test suite's 1..200)."""

    def __init__(self) -> None:
        self._next = os.getpid() % 32

    def __call__(self) -> int:
        self._next = (self._next + 1) % 32
        return 201 + self._next


def child_env(domain: int, extra: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """Return the environment of the run's processes on ``domain`` (localhost only)."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_CONSOLE_OUTPUT_FORMAT'] = LOG_FORMAT
    env.update(extra or {})
    return env


def container_cmd(nodes: Sequence[str], params: Optional[str]) -> List[str]:
    """Return the command of a container running ``nodes``."""
    cmd = [sys.executable, '-m', 'almega_fto_ros.bench.composed', '--nodes', ','.join(nodes)]
    if params:
        cmd += ['--ros-args', '--params-file', params]
    return cmd


# --- the harness node ------------------------------------------------------------------------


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
            from ..bench.floor_nodes import RELAYED_TOPIC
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


class CpuSnapshots:
    """Reads the CPU time of the run's processes, of the machine and of the instruments.

    Args:
        procs: ``{label: [pid, ...]}`` of the processes under test.
        instruments: Pids of the measuring processes (this tool is always one): neither the
            run nor "other load".
    """

    def __init__(self, procs: Dict[str, List[int]], instruments: Sequence[int] = ()) -> None:
        self.procs = procs
        self.instruments = [os.getpid()] + list(instruments)
        self.last: Dict[int, float] = {}

    def _cpu(self, pid: int) -> float:
        cpu = proc_cpu_s(pid)
        if cpu is None:
            cpu = self.last.get(pid, 0.0)
        self.last[pid] = cpu
        return cpu

    def __call__(self) -> dict:
        per = {name: sum(self._cpu(pid) for pid in pids) for name, pids in self.procs.items()}
        return {'procs': per, 'machine': machine_busy_s(),
                'instruments': sum(self._cpu(pid) for pid in self.instruments)}


def cpu_between(a: dict, b: dict) -> Tuple[float, Dict[str, float], float, float]:
    """Return the CPU time from snapshot a to b [s]: of the run, per process of the run, of the
    other processes of the machine, and in interrupts (machine-wide)."""
    per = {k: b['procs'][k] - a['procs'][k] for k in a['procs']}
    ours = sum(per.values())
    other = (b['machine'][0] - a['machine'][0]) - ours - (b['instruments'] - a['instruments'])
    return ours, per, max(other, 0.0), b['machine'][1] - a['machine'][1]


# --- run specifications ----------------------------------------------------------------------


def our_params(workdir: Path, extra: List[str]) -> Tuple[str, Dict[str, List[str]]]:
    """Write the merged params file as ``bringup`` does; return it and bringup's commands."""
    args = bringup.parse_args(['--scenario', 'paper_table1', '--no-status'] + extra)
    cmds = bringup.child_commands(args, str(workdir))
    return str(workdir / 'params.yaml'), cmds


def floor_params(workdir: Path, rate: float, record: bool) -> str:
    """Write the floor's params file (rate; the simulator's start handshake as ours)."""
    sim = {'rate_hz': float(rate), 'wait_subscribers': 3 if record else 2,
           'start_settle': bringup.RECORD_START_SETTLE if record else 0.5}
    path = workdir / 'floor_params.yaml'
    path.write_text(yaml.safe_dump({'floor_sim': {'ros__parameters': sim}}))
    return str(path)


def realtime_spec(kind: str, layout: str, record: bool, rate: float,
                  workdir: Path) -> Tuple[List[Tuple[str, List[str], bool]], Dict[str, str]]:
    """Return the processes of a real-time run (start order) and the node names.

    Each entry is ``(label, command, is_container)``; the simulator (or the container holding
    it) comes last, so its start handshake sees the others.
    """
    if kind == 'ours':
        extra = ['--rate', repr(float(rate))]
        if record:
            extra += ['--record', str(workdir / 'run.mcap')]
        params, cmds = our_params(workdir, extra)
        procs = []
        if record:
            procs.append(('mcap_recorder', cmds[bringup.RECORDER[0]], False))
        if layout == 'composed':
            procs.append(('composed', container_cmd(['observer', 'controller', 'sim'], params),
                          True))
        else:
            procs += [(name, container_cmd([name], params), True)
                      for name in ('observer', 'controller', 'sim')]
        return procs, OURS
    params = floor_params(workdir, rate, record)
    nodes = (['floor_recorder'] if record else []) + ['floor_observer', 'floor_relay']
    if layout == 'composed':
        procs = [('composed', container_cmd(nodes + ['floor_sim'], params), True)]
    else:
        procs = [(name, container_cmd([name], params), True) for name in nodes + ['floor_sim']]
    return procs, FLOOR


def start_processes(spec, env, workdir: Path, procs: List[Proc],
                    record_kind: Optional[str]) -> List[Proc]:
    """Start the processes of ``spec`` in order, appending each to ``procs`` as it starts (so
    that the caller's ``finally`` stops them even when a later one fails); with our recorder,
    start the simulator only once the recorder has subscribed to the controller's and the
    observer's topics (as ``bringup --record`` does)."""
    for label, cmd, container in spec:
        if record_kind == 'ours' and label in ('sim', 'composed') and procs:
            wait_recorder(procs[0], procs)
        procs.append(Proc(label, cmd, env, workdir / f'{label}.log', container))
    return procs


def wait_recorder(recorder: Proc, procs: Sequence[Proc], timeout: float = 30.0) -> None:
    """Wait until ``mcap_recorder`` logged a subscription to each topic bringup waits for.

    In the composed layout there is no observer publisher before the container starts, so
    the wait is skipped there (the simulator's handshake waits for the recorder's
    ``/joint_states`` subscription and ``start_settle`` covers the rest).
    """
    if len(procs) < 3:
        return
    want = set(bringup.RECORDED_BEFORE_START)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        seen = set(m.group(1) for m in bringup.RecorderReady.PATTERN.finditer(recorder.text()))
        if want <= seen:
            return
        for p in procs:
            if not p.alive():
                raise BenchError(f'{p.name} exited with {p.popen.returncode} before the '
                                 'recorder was ready')
        time.sleep(0.05)
    raise BenchError(f'the recorder did not subscribe to {sorted(want)} in {timeout:g} s')


# --- one real-time run -----------------------------------------------------------------------


def recorder_counts(text: str) -> Dict[str, int]:
    """Parse ``mcap_recorder``'s ``<topic>: <count>`` lines."""
    counts = {}
    for line in text.splitlines():
        match = COUNT_LINE.match(line.strip())
        if match:
            counts[match.group(1)] = int(match.group(2))
    return counts


def stop_and_count(procs: List[Proc], harness: Harness, names: Dict[str, str],
                   record: bool, kind: str, drain: float = DRAIN) -> Dict[str, object]:
    """Quiesce, drain, stop; return the final counters and the lost messages.

    Raises:
        BenchError: A node's final counters did not arrive.
    """
    containers = [p for p in procs if p.container]
    for p in containers:
        p.signal(signal.SIGUSR1)
    time.sleep(drain)
    # Final counters while every process still runs (SIGUSR2: report now), asked again every
    # second for up to 15 s from the containers whose report has not arrived yet.
    t_stop = time.monotonic()
    stop_ns = time.time_ns()  # a report asked for now carries a later stamp than any before
    wanted = dict(names, **({'recorder': '/floor_recorder'} if record and kind == 'floor'
                            else {}))
    final: Dict[str, Record] = {}
    deadline = t_stop + 15.0
    while len(final) < len(wanted) and time.monotonic() < deadline:
        for p in containers:
            p.signal(signal.SIGUSR2)
        until = time.monotonic() + 1.0
        while len(final) < len(wanted) and time.monotonic() < until:
            for role, name in wanted.items():
                recs = [r for r in harness.of(name) if r.stamp >= stop_ns]
                if recs and role not in final:
                    final[role] = recs[0]
            time.sleep(0.02)
    missing = [wanted[r] for r in wanted if r not in final]
    for p in procs:
        p.signal(signal.SIGINT)
    codes = {p.name: p.wait(30.0 if not p.container else 10.0) for p in procs}
    if missing:
        raise BenchError(f'no final diagnostics from {", ".join(missing)} in 15 s')
    states = int(final['sim'].num('states_published'))
    counts = {
        'states': states,
        'commands_received': int(final['sim'].num('commands_received')),
        'controller_states': int(final['controller'].num('states_received')),
        'commands': int(final['controller'].num('commands_published')),
        'updates': int(final['observer'].num('updates')),
    }
    lost = {
        'observer': counts['states'] - counts['updates'],
        'controller': counts['states'] - counts['controller_states'],
        'commands': counts['commands'] - counts['commands_received'],
    }
    recorded: Dict[str, int] = {}
    if record:
        if kind == 'ours':
            rec = next(p for p in procs if p.name == 'mcap_recorder')
            recorded = recorder_counts(rec.text())
        else:
            recorded = {k[len('recorded['):-1]: int(v) for k, v in final['recorder'].values.items()
                        if k.startswith('recorded[')}
        lost['recorder'] = sum(abs(counts[want] - recorded.get(topic, 0))
                               for topic, want in RECORDED_EXPECTED.items())
    # A negative difference (more received than published) means a foreign publisher on the
    # run's domain: counted as lost too, so that the run cannot pass.
    result = {'counts': counts, 'lost_detail': lost,
              'lost': int(sum(abs(v) for v in lost.values())),
              'exit_codes': codes, 'recorded': recorded}
    return result


#: ``{'dir': Path}``: where the logs of failed runs are copied (set by :func:`main`).
KEEP_LOGS: Dict[str, Path] = {}


def keep_logs(workdir: Path, name: str) -> None:
    """Copy the logs of a failed run into ``KEEP_LOGS['dir']/logs/<name>/``."""
    import shutil
    dest = KEEP_LOGS['dir'] / 'logs' / name
    dest.mkdir(parents=True, exist_ok=True)
    for log in workdir.glob('*.log'):
        shutil.copy(log, dest / log.name)


def wait_quiet(timeout: float, limit: float = QUIET_LOAD) -> float:
    """Wait until the other processes of the machine use less than ``limit`` cores over one
    second (at most ``timeout`` seconds); return the last load measured [cores]."""
    end = time.monotonic() + timeout
    me = os.getpid()
    while True:
        busy0, me0 = machine_busy_s()[0], proc_cpu_s(me) or 0.0
        time.sleep(1.0)
        load = (machine_busy_s()[0] - busy0) - ((proc_cpu_s(me) or 0.0) - me0)
        if load < limit or time.monotonic() >= end:
            return load


def realtime_run(kind: str, config: str, rate: float, window: float, warmup: float,
                 domains: Domains, log=print, quiet_timeout: float = 0.0,
                 drain: float = DRAIN) -> Dict[str, object]:
    """Run one configuration at one rate; return its row (see the module docstring)."""
    label, layout, record = CONFIGS[config]
    domain = domains()
    row: Dict[str, object] = {'config': config, 'label': label, 'kind': kind,
                              'rate_hz': float(rate), 'domain': domain}
    if quiet_timeout > 0:
        row['load_before_cores'] = wait_quiet(quiet_timeout)
    with tempfile.TemporaryDirectory(prefix='bench_ros_') as tmp:
        workdir = Path(tmp)
        spec, names = realtime_spec(kind, layout, record, rate, workdir)
        env = child_env(domain)
        harness = Harness(domain, names['sim'],
                          priority=SCHED['probe_priority'] if SCHED['prefix'] else 0)
        procs: List[Proc] = []
        probe: Optional[Proc] = None
        try:
            probe = Proc('stall_probe', [sys.executable, '-m', 'almega_fto_ros.bench.stall_probe',
                                         '--rate', repr(float(rate)),
                                         '--priority', str(SCHED['probe_priority']),
                                         '--out', str(workdir / 'probe.json')],
                         env, workdir / 'stall_probe.log', container=False, under_test=False)
            start_processes(spec, env, workdir, procs, 'ours' if record else None)
            snap = CpuSnapshots({p.name: [p.pid] for p in procs}, [probe.pid])
            harness.snapshot = snap
            first = harness.wait_record(names['sim'],
                                        lambda r: r.num('states_published') > 0, 60.0, procs,
                                        'the first state')
            w0 = harness.wait_record(names['sim'], lambda r: r.recv >= first.recv + warmup,
                                     warmup + 10.0, procs, 'the window start')
            w1 = harness.wait_record(
                names['sim'], lambda r: r.stamp >= w0.stamp + (window - 0.5) * NS,
                window + 30.0, procs, 'the window end')
            alive = all(p.alive() for p in procs)
            row.update(window_figures(w0, w1, rate))
            row.update(probe_figures(probe, workdir / 'probe.json', w0, w1, rate))
            row.update(stop_and_count(procs, harness, names, record, kind, drain))
            row['all_alive'] = alive
            reasons = []
            if not alive:
                reasons.append('a process died')
            if row['lost']:
                reasons.append(f"{row['lost']} lost ({row['lost_detail']})")
            excess = row['missed_ticks'] - row['machine_missed_ticks']
            row['excess_missed_ticks'] = excess
            row['excess_missed_fraction'] = max(excess, 0.0) / (row['window_s'] * rate)
            row['meets_strict_deadline'] = row['missed_fraction'] < MAX_MISSED_FRACTION
            if row['excess_missed_fraction'] >= MAX_EXCESS_MISSED:
                reasons.append(f"{excess:.0f} slots missed beyond the machine's "
                               f"({100 * row['excess_missed_fraction']:.1f} %)")
            row['passed'] = not reasons
            row['reason'] = '; '.join(reasons) or 'ok'
        except BenchError as exc:
            row.update(passed=False, reason=str(exc)[:400])
        finally:
            for p in procs + ([probe] if probe is not None else []):
                p.kill_group()
            harness.close()
            if not row.get('passed') and KEEP_LOGS.get('dir'):
                keep_logs(workdir, f"{config}_{kind}_{rate:g}Hz_domain{domain}")
    log(format_run(row))
    return row


def window_figures(w0: Record, w1: Record, rate: float) -> Dict[str, object]:
    """Return the steps, missed slots and CPU figures of the window from w0 to w1."""
    elapsed = (w1.stamp - w0.stamp) / NS
    steps = w1.num('steps') - w0.num('steps')
    expected = elapsed * rate
    missed = expected - steps
    cpu, per, other, irq = cpu_between(w0.cpu, w1.cpu)
    # The simulator's own deadline counter, when it has one (ticks > 1 period late).
    overruns = w1.num('overruns') - w0.num('overruns')
    return {
        'overruns': overruns, 'overrun_fraction': overruns / steps if steps > 0 else math.nan,
        'window_s': elapsed, 'steps': steps, 'achieved_rate_hz': steps / elapsed,
        'missed_ticks': max(missed, 0.0),
        'missed_fraction': max(missed - 1.0, 0.0) / expected,
        'cpu_s': cpu, 'cores': cpu / elapsed,
        'cpu_per_step_ms': 1e3 * cpu / steps if steps > 0 else math.nan,
        'cores_per_process': {k: v / elapsed for k, v in per.items()},
        'other_load_cores': other / elapsed, 'irq_cores': irq / elapsed,
    }


def probe_figures(probe: Proc, path: Path, w0: Record, w1: Record,
                  rate: float) -> Dict[str, object]:
    """Stop the stall probe; return its missed slots over the window (receive times of the
    two diagnostics that bound it, monotonic clock)."""
    from ..bench.stall_probe import window_counts
    probe.signal(signal.SIGINT)
    if probe.wait(10.0) != 0 or not path.is_file():
        raise BenchError('the stall probe did not finish: ' + probe.text()[-300:])
    data = json.loads(path.read_text())
    c = window_counts(data, w0.recv, w1.recv)
    return {'machine_missed_ticks': max(c['missed'], 0.0),
            'machine_missed_fraction': max(c['missed'] - 1.0, 0.0) / c['expected'],
            'machine_overruns': c['overruns'],
            'machine_overrun_fraction': c['overruns'] / max(c['ticks'], 1),
            'machine_probe_fifo': bool(data['sched_fifo'])}


def format_run(row: Dict[str, object]) -> str:
    """Return one log line for a run."""
    if 'cpu_per_step_ms' not in row:
        return (f"{row['label']:<24} {row['kind']:<5} {row['rate_hz']:6.0f} Hz  FAILED: "
                f"{row['reason']}")
    return (f"{row['label']:<24} {row['kind']:<5} {row['rate_hz']:6.0f} Hz  "
            f"{'pass' if row['passed'] else 'FAIL'}  {row['achieved_rate_hz']:7.1f} steps/s  "
            f"{row['cpu_per_step_ms']:.3f} ms CPU/step  {row['cores']:.2f} cores  "
            f"lost {row.get('lost', '?')}  missed {row['missed_ticks']:.0f} "
            f"(machine {row.get('machine_missed_ticks', math.nan):.0f}) overruns "
            f"{row['overruns']:.0f} (machine {row.get('machine_overruns', math.nan):.0f})  "
            f"other load {row['other_load_cores']:.2f} irq {row['irq_cores']:.2f}  "
            f"({row['reason']})")


def rate_search(config: str, rates: Sequence[float], window: float, warmup: float,
                domains: Domains, log=print, quiet_timeout: float = 0.0,
                drain: float = DRAIN) -> List[dict]:
    """Run ours and the floor at ascending rates; each side stops at its first failure.

    In the full run (``quiet_timeout > 0``) a failure counts only when it repeats: a failed
    run is run once more (after waiting for a quiet machine) and the second run decides; both
    rows are kept, the first marked ``superseded``. One 30 s window misses 1-2 % of its slots
    to the host alone, with outliers near the 2 % criterion at any rate (the first full run
    stopped ours with the recorder at 100 Hz on 2.3 %, with 0.6 core in use).
    """
    rows = []
    going = {'floor': True, 'ours': True}
    for rate in rates:
        for kind in ('floor', 'ours'):
            if going[kind]:
                row = realtime_run(kind, config, rate, window, warmup, domains, log,
                                   quiet_timeout, drain)
                if not row['passed'] and quiet_timeout > 0:
                    row['superseded'] = True
                    rows.append(row)
                    log('  (failed: once more, the second run counts)')
                    row = realtime_run(kind, config, rate, window, warmup, domains, log,
                                       quiet_timeout, drain)
                rows.append(row)
                going[kind] = bool(row['passed'])
        if not any(going.values()):
            break
    return rows


def summarize_realtime(rows: List[Dict[str, object]], reference_rate: float) -> List[dict]:
    """Return one summary per configuration: sustained rates and CPU per step vs the floor."""
    out = []
    for config, (label, _, _) in CONFIGS.items():
        mine = [r for r in rows if r['config'] == config and not r.get('superseded')]
        if not mine:
            continue
        best = {}
        for kind in ('ours', 'floor'):
            passed = [r['rate_hz'] for r in mine if r['kind'] == kind and r['passed']]
            best[kind] = max(passed) if passed else 0.0
        ref = {}
        for kind in ('ours', 'floor'):
            at = [r for r in mine if r['kind'] == kind and r['rate_hz'] == reference_rate
                  and 'cpu_per_step_ms' in r]
            ref[kind] = at[0]['cpu_per_step_ms'] if at else math.nan
        both = [r['rate_hz'] for r in mine if r['kind'] == 'ours' and r['passed']
                and any(f['kind'] == 'floor' and f['passed'] and f['rate_hz'] == r['rate_hz']
                        for f in mine)]
        by_rate = {}
        for r in mine:
            f = [x for x in mine if x['kind'] == 'floor' and x['rate_hz'] == r['rate_hz']
                 and 'cpu_per_step_ms' in x]
            if r['kind'] == 'ours' and 'cpu_per_step_ms' in r and f:
                by_rate[r['rate_hz']] = r['cpu_per_step_ms'] / f[0]['cpu_per_step_ms']
        out.append({
            'config': config, 'label': label,
            'ours_max_rate_hz': best['ours'], 'floor_max_rate_hz': best['floor'],
            'rate_ratio': best['ours'] / best['floor'] if best['floor'] else math.nan,
            'reference_rate_hz': reference_rate,
            'ours_cpu_per_step_ms': ref['ours'], 'floor_cpu_per_step_ms': ref['floor'],
            'cpu_ratio': ref['ours'] / ref['floor'],
            'highest_rate_both_pass_hz': max(both) if both else 0.0,
            'cpu_ratio_by_rate': {f'{k:g}': v for k, v in sorted(by_rate.items())},
            # The CPU of one run varies by +-20 % with the load of the host (see BENCHMARKS.md):
            # the median over every rate both sides ran is the robust figure.
            'cpu_ratio_median': float(np.median(list(by_rate.values()))) if by_rate
            else math.nan,
            'tried_up_to_hz': max(r['rate_hz'] for r in mine),
        })
    return out


# --- latency ---------------------------------------------------------------------------------


def _latency_stats(values_ns: List[int]) -> Dict[str, float]:
    arr = np.asarray(values_ns, dtype=float) / 1e6
    if not len(arr):
        return {'count': 0, 'p50_ms': math.nan, 'p90_ms': math.nan, 'p99_ms': math.nan,
                'max_ms': math.nan}
    return {'count': int(len(arr)), 'p50_ms': float(np.percentile(arr, 50)),
            'p90_ms': float(np.percentile(arr, 90)), 'p99_ms': float(np.percentile(arr, 99)),
            'max_ms': float(arr.max())}


def latency_run(layout: str, window: float, warmup: float, domains: Domains,
                log=print) -> Dict[str, object]:
    """Measure the state -> estimate and state -> relay latencies at the default rate."""
    from ..bench.floor_nodes import RELAYED_TOPIC
    domain = domains()
    row: Dict[str, object] = {'layout': layout, 'rate_hz': DEFAULT_RATE, 'domain': domain}
    with tempfile.TemporaryDirectory(prefix='bench_ros_lat_') as tmp:
        workdir = Path(tmp)
        spec, names = realtime_spec('ours', layout, False, DEFAULT_RATE, workdir)
        spec.insert(0, ('bench_relay', container_cmd(['bench_relay'], None), True))
        env = child_env(domain)
        harness = Harness(domain, names['sim'], probe=True)
        procs: List[Proc] = []
        try:
            start_processes(spec, env, workdir, procs, None)
            harness.wait_record(names['sim'], lambda r: r.num('states_published') > 0,
                                60.0, procs, 'the first state')
            # The window starts once the probe receives all three topics (its subscriptions
            # match later than the nodes', which the simulator waits for), after the warm-up.
            deadline = time.monotonic() + 30.0
            while not all(harness.samples[t] for t in harness.samples):
                if time.monotonic() > deadline or not all(p.alive() for p in procs):
                    raise BenchError('the latency probe received nothing on '
                                     + ', '.join(t for t in harness.samples
                                                 if not harness.samples[t]))
                time.sleep(0.05)
            start = time.monotonic() + warmup
            end = start + window
            while time.monotonic() < end + 0.2:
                if not all(p.alive() for p in procs):
                    raise BenchError('a process died during the latency window')
                time.sleep(0.1)
            state = {k: v for k, v in list(harness.samples['/joint_states'].items())
                     if start <= v[2] <= end}
            pairs = {'estimate': dict(harness.samples['/fto_observer/external_joint_torques']),
                     'relay': dict(harness.samples[RELAYED_TOPIC])}
            for name, out in pairs.items():
                common = [s for s in out if s in state]
                row[name] = _latency_stats([out[s][0] - state[s][0] for s in common])
                row[f'{name}_delivery'] = _latency_stats([out[s][1] - state[s][0]
                                                          for s in common])
            row['states_seen'] = len(state)
            row['p99_ratio'] = row['estimate']['p99_ms'] / row['relay']['p99_ms']
            row['ok'] = True
        except BenchError as exc:
            row.update(ok=False, reason=str(exc)[:400])
        finally:
            for p in procs:
                p.kill_group()
            harness.close()
    if row.get('ok'):
        log(f"latency ({layout}): estimate p50 {row['estimate']['p50_ms']:.3f} p99 "
            f"{row['estimate']['p99_ms']:.3f} max {row['estimate']['max_ms']:.3f} ms; relay "
            f"p50 {row['relay']['p50_ms']:.3f} p99 {row['relay']['p99_ms']:.3f} max "
            f"{row['relay']['max_ms']:.3f} ms ({row['estimate']['count']} samples)")
    else:
        log(f"latency ({layout}): FAILED: {row.get('reason')}")
    return row


# --- lockstep --------------------------------------------------------------------------------


LOCKSTEP_RUNS = {
    'bringup': 'bringup --mode lockstep (3 processes)',
    'bringup_record': 'bringup --mode lockstep --record (main job)',
    'composed': 'composed container, lockstep',
}


def lockstep_run(which: str, duration: float, domains: Domains, log=print) -> Dict[str, object]:
    """Run the system in lockstep on paper_table1 for ``duration`` simulated seconds."""
    domain = domains()
    row: Dict[str, object] = {'run': which, 'label': LOCKSTEP_RUNS[which],
                              'duration_s': duration, 'domain': domain}
    with tempfile.TemporaryDirectory(prefix='bench_ros_ls_') as tmp:
        workdir = Path(tmp)
        env = child_env(domain)
        harness = Harness(domain, OURS['sim'])
        proc: Optional[Proc] = None
        try:
            if which == 'composed':
                params, _ = our_params(workdir, ['--mode', 'lockstep', '--duration',
                                                 repr(duration)])
                proc = Proc('composed', container_cmd(['observer', 'controller', 'sim'], params),
                            env, workdir / 'composed.log')
            else:
                cmd = [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--mode', 'lockstep',
                       '--duration', repr(duration), '--no-status', '--domain-id', str(domain)]
                if which == 'bringup_record':
                    cmd += ['--record', str(workdir / 'lockstep.mcap')]
                proc = Proc(which, cmd, env, workdir / 'bringup.log', container=False)
            # Every node exists once the simulator reports (bringup starts it last); the CPU is
            # that of the nodes (and the recorder), not of bringup's supervising process.
            # The CPU of the nodes (and the recorder), not of bringup's supervising process,
            # sampled every 50 ms until the run ends by itself.
            expected = 1 if which == 'composed' else 3 + (which == 'bringup_record')
            to_mono = time.monotonic() - time.time()  # system clock -> monotonic [s]
            snap: Optional[CpuSnapshots] = None
            samples = []
            end = time.monotonic() + duration * 20 + 120
            scans = 0
            while proc.alive() and time.monotonic() < end:
                if snap is None and scans % 5 == 0:
                    pids = [p for p in group_pids(proc.pid) if p != proc.pid or expected == 1]
                    if len(pids) >= expected:
                        snap = CpuSnapshots({str(p): [p] for p in pids})
                scans += 1
                if snap is not None:
                    samples.append((time.monotonic(), snap()))
                time.sleep(0.05)
            code = proc.wait(10.0)
            if code is None:
                raise BenchError('the lockstep run did not end')
            text = proc.text()
            match = COMPLETE.search(text)
            if code != 0 or not match:
                raise BenchError(f'the run ended with {code} without "run complete": '
                                 + text[-600:].replace('\n', ' | '))
            t_end, steps_end, sim_end = float(match.group(1)), int(match.group(2)), \
                float(match.group(3))
            # Start: the simulator's "first state published" log line (t = 0), else its first
            # diagnostics message with steps > 0.
            start = FIRST_STATE.search(text)
            if start:
                t_start, sim_first, steps_first = float(start.group(1)), 0.0, 0.0
                row['start_from'] = 'first-state log line'
            else:
                firsts = [r for r in harness.of(OURS['sim']) if r.num('steps') > 0]
                if not firsts:
                    raise BenchError('no start time: neither a "first state published" line '
                                     'nor a diagnostics message during the run')
                t_start = firsts[0].stamp / NS
                sim_first, steps_first = firsts[0].num('sim_time'), firsts[0].num('steps')
                row['start_from'] = 'first diagnostics message'
            wall = t_end - t_start
            row['x_real_time'] = (sim_end - sim_first) / wall
            row['steps_per_s'] = (steps_end - steps_first) / wall
            row['steps'] = steps_end
            t_a, t_b = t_start + to_mono, t_end + to_mono
            inside = [x for x in samples if t_a <= x[0] <= t_b]
            if len(inside) >= 2 and inside[-1][0] > inside[0][0]:
                (ta, a), (tb, b) = inside[0], inside[-1]
                cpu, _, other, irq = cpu_between(a, b)
                row['cpu_per_step_ms'] = 1e3 * cpu / ((tb - ta) * row['steps_per_s'])
                row['cores'] = cpu / (tb - ta)
                row['other_load_cores'] = other / (tb - ta)
                row['irq_cores'] = irq / (tb - ta)
            else:
                row['cpu_per_step_ms'] = row['cores'] = math.nan
                row['other_load_cores'] = row['irq_cores'] = math.nan
            row['ok'] = True
        except BenchError as exc:
            row.update(ok=False, reason=str(exc)[:400])
        finally:
            if proc is not None:
                proc.kill_group()
            harness.close()
    if row.get('ok'):
        log(f"lockstep {which}: {row['x_real_time']:.3f} x real time "
            f"({row['steps_per_s']:.0f} steps/s), {row['cpu_per_step_ms']:.3f} ms CPU/step")
    else:
        log(f"lockstep {which}: FAILED: {row.get('reason')}")
    return row


# --- profile ---------------------------------------------------------------------------------


def classify(filename: str, func: str) -> str:
    """Return the group of a profiled function: rclpy, numerics, node adapters, messages."""
    if '/rclpy/' in filename or '_rclpy_pybind11' in func or 'contextlib' in filename:
        return 'rclpy (executor, bindings; contextlib is its ExitStack)'
    if '/almega_fto_ros/core/' in filename or 'pinocchio' in func or '/numpy/' in filename:
        return 'numerics (core, numpy, pinocchio)'
    if '/almega_fto_ros/nodes/' in filename:
        return 'node adapters (conversion, callbacks)'
    if '/msg/_' in filename:
        return 'message classes (field setters)'
    return 'other (builtins, ...)'


def profile_breakdown(stats: pstats.Stats) -> Dict[str, float]:
    """Split the profiled time of the container into where it goes [s].

    - ``callbacks``: cumulative time of the functions the executor calls (their callers
      include rclpy's ``await_or_execute``): our timer and subscription callbacks;
    - ``publish``: cumulative time of ``Publisher.publish`` (serialization, DDS write);
    - ``numerics``: cumulative time of the ``almega_fto_ros/core`` functions called from
      outside the core (simulator step, controller cycle, observer update, detector, wrench);
    - ``take``: cumulative time of taking messages (``take_message``: DDS read and
      deserialization);
    - ``executor``: the rest of the total: building and waiting on the wait set, scheduling.
    """
    total = sum(v[2] for v in stats.stats.values())
    callbacks = publish = numerics = take = 0.0
    for (filename, _line, func), (_cc, _nc, _tt, ct, callers) in stats.stats.items():
        if any(c[2] == 'await_or_execute' for c in callers):
            callbacks += ct
        if filename.endswith('rclpy/publisher.py') and func == 'publish':
            publish += ct
        if '/almega_fto_ros/core/' in filename and any(
                '/almega_fto_ros/core/' not in c[0] for c in callers):
            numerics += ct
        if 'take_message' in func:
            take += ct
    return {'total_s': total, 'callbacks_s': callbacks, 'publish_s': publish,
            'numerics_s': numerics, 'take_s': take,
            'node_code_s': max(callbacks - publish - numerics, 0.0),
            'executor_s': max(total - callbacks - take, 0.0)}


def profile_run(window: float, warmup: float, domains: Domains, log=print) -> Dict[str, object]:
    """cProfile the composed container at the default rate; return the top functions."""
    domain = domains()
    row: Dict[str, object] = {'rate_hz': DEFAULT_RATE, 'window_s': window}
    with tempfile.TemporaryDirectory(prefix='bench_ros_prof_') as tmp:
        workdir = Path(tmp)
        spec, names = realtime_spec('ours', 'composed', False, DEFAULT_RATE, workdir)
        prof = workdir / 'composed.prof'
        env = child_env(domain, {'ALMEGA_BENCH_PROFILE': str(prof)})
        harness = Harness(domain, names['sim'])
        procs: List[Proc] = []
        try:
            start_processes(spec, env, workdir, procs, None)
            first = harness.wait_record(names['sim'], lambda r: r.num('states_published') > 0,
                                        60.0, procs, 'the first state')
            harness.wait_record(names['sim'], lambda r: r.recv >= first.recv + warmup + window,
                                warmup + window + 30.0, procs, 'the end of the profile')
            for p in procs:
                p.signal(signal.SIGINT)
                p.wait(15.0)
            stats = pstats.Stats(str(prof))
            total = sum(v[2] for v in stats.stats.values())  # own time of every function
            groups: Dict[str, float] = {}
            top = []
            for (filename, line, func), (_cc, calls, tt, ct, _) in stats.stats.items():
                group = classify(filename, func)
                groups[group] = groups.get(group, 0.0) + tt
                top.append((tt, ct, calls, f'{Path(filename).name}:{line}({func})', group))
            top.sort(reverse=True)
            row['total_own_s'] = total
            row['breakdown'] = profile_breakdown(stats)
            row['groups'] = {g: {'own_s': t, 'share': t / total}
                             for g, t in sorted(groups.items(), key=lambda kv: -kv[1])}
            row['top'] = [{'function': name, 'group': group, 'own_s': tt, 'cum_s': ct,
                           'calls': calls, 'share': tt / total}
                          for tt, ct, calls, name, group in top[:15]]
            row['ok'] = True
        except (BenchError, OSError) as exc:
            row.update(ok=False, reason=str(exc)[:400])
        finally:
            for p in procs:
                p.kill_group()
            harness.close()
    if row.get('ok'):
        log('profile: ' + ', '.join(f"{g} {100 * v['share']:.0f} %"
                                    for g, v in row['groups'].items()))
    else:
        log(f"profile: FAILED: {row.get('reason')}")
    return row


# --- the whole benchmark ---------------------------------------------------------------------


class Settings:
    """What one benchmark run does (the command line, or ``--quick``'s smaller values).

    Args:
        quick: The smoke-test settings.
        sections: Sections to run (subset of :data:`SECTIONS`).
        configs: Real-time configurations (subset of :data:`CONFIGS`).
        rates: Rates to try [Hz]; None for the default.
        window: Measured window per run [s]; None for the default.
        lockstep_duration: Simulated seconds per lockstep run; None for the default.
    """

    def __init__(self, quick: bool, sections: Sequence[str], configs: Sequence[str],
                 rates: Optional[Sequence[float]] = None, window: Optional[float] = None,
                 lockstep_duration: Optional[float] = None) -> None:
        self.quick = quick
        self.sections = list(sections)
        self.configs = list(configs)
        self.rates = sorted(rates or (QUICK_RATES if quick else RATES))
        self.window = window or (1.5 if quick else 30.0)
        self.warmup = 0.0 if quick else 2.0
        self.latency_window = self.window
        self.latency_layouts = ['processes'] if quick else ['processes', 'composed']
        self.lockstep_duration = lockstep_duration or (1.0 if quick else 5.0)
        self.lockstep_runs = ['bringup'] if quick else list(LOCKSTEP_RUNS)
        #: How long to wait for a quiet machine before each run [s] (0: do not wait).
        self.quiet_timeout = 0.0 if quick else 20.0
        self.drain = 1.0 if quick else DRAIN
        self.reference_rate = DEFAULT_RATE if DEFAULT_RATE in self.rates else self.rates[0]
        #: Niceness and scheduling policy of the processes under test (set by :func:`main`).
        self.nice = 0
        self.scheduling = 'SCHED_OTHER'

    def as_dict(self) -> Dict[str, object]:
        """Return the settings for the JSON output."""
        return {'quick': self.quick, 'sections': self.sections, 'configs': self.configs,
                'rates_hz': self.rates, 'window_s': self.window, 'warmup_s': self.warmup,
                'latency_window_s': self.latency_window, 'latency_layouts': self.latency_layouts,
                'lockstep_duration_s': self.lockstep_duration,
                'lockstep_runs': self.lockstep_runs, 'quiet_timeout_s': self.quiet_timeout,
                'quiet_load_cores': QUIET_LOAD, 'reference_rate_hz': self.reference_rate,
                'nice': self.nice, 'scheduling': self.scheduling,
                'drain_s': self.drain}


def run_bench_ros(settings: Settings, log=print) -> Dict[str, object]:
    """Run the selected sections; return the results (see the module docstring)."""
    st = settings
    domains = Domains()
    results: Dict[str, object] = {
        'machine': machine_info(), 'settings': st.as_dict(),
        'targets': {'cpu_ratio_max': TARGET_CPU_RATIO, 'rate_ratio_min': TARGET_RATE_RATIO,
                    'latency_p99_ratio_max': TARGET_LATENCY_RATIO,
                    'missed_fraction_max': MAX_MISSED_FRACTION,
                    'excess_missed_fraction_max': MAX_EXCESS_MISSED},
        'realtime': [], 'realtime_summary': [], 'latency': [], 'lockstep': [],
    }
    t0 = time.monotonic()

    def quiet() -> None:
        if st.quiet_timeout > 0:
            wait_quiet(st.quiet_timeout)

    if 'realtime' in st.sections:
        for config in st.configs:
            results['realtime'] += rate_search(config, st.rates, st.window, st.warmup, domains,
                                               log, st.quiet_timeout, st.drain)
        results['realtime_summary'] = summarize_realtime(results['realtime'],
                                                         st.reference_rate)
    if 'latency' in st.sections:
        for layout in st.latency_layouts:
            quiet()
            results['latency'].append(latency_run(layout, st.latency_window, st.warmup,
                                                  domains, log))
    if 'lockstep' in st.sections:
        for which in st.lockstep_runs:
            quiet()
            results['lockstep'].append(lockstep_run(which, st.lockstep_duration, domains, log))
    if 'profile' in st.sections:
        quiet()
        results['profile'] = profile_run(st.window, st.warmup, domains, log)
    results['machine']['loadavg_end'] = os.getloadavg()[0]
    results['settings']['total_wall_s'] = time.monotonic() - t0
    return results


# --- output ----------------------------------------------------------------------------------


def _f(x, fmt: str = '.3f') -> str:
    return '-' if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def to_markdown(results: Dict[str, object]) -> str:
    """Return the results as a Markdown document (machine header, then one table each)."""
    m, s, t = results['machine'], results['settings'], results['targets']
    lines = ['# almega_fto_ros ROS 2 benchmark (bench_ros)', '',
             f"- machine: {m['cores']} cores, {m['cpu']}; {m['platform']}",
             f"- Python {m['python']}, rclpy {m['rclpy']}, {m['rmw']}, numpy {m['numpy']}, "
             f"pinocchio {m['pinocchio']}",
             f"- {m['date']}; load average {m['loadavg_start']:.2f} at the start, "
             f"{m.get('loadavg_end', math.nan):.2f} at the end (shared machine: see the "
             "'other load' columns)",
             f"- {'quick run; ' if s['quick'] else ''}window {s['window_s']:g} s after "
             f"{s['warmup_s']:g} s warm-up per run; rates tried "
             f"{', '.join(f'{r:g}' for r in s['rates_hz'])} Hz; reference rate "
             f"{s['reference_rate_hz']:g} Hz; processes under test: {s['scheduling']}, "
             f"nice {s['nice']}; "
             f"whole benchmark {s['total_wall_s']:.0f} s", '']
    if results['realtime']:
        lines += ['## Real time: sustained rate and CPU per step, ours vs the floor', '',
                  f"Sustained = zero lost messages and fewer than "
                  f"{100 * t['excess_missed_fraction_max']:g} % of the timer slots missed "
                  "beyond those the machine alone missed (stall probe, same window). Targets: "
                  f"CPU per step <= {t['cpu_ratio_max']:g} x the floor's, sustained rate >= "
                  f"{t['rate_ratio_min']:g} x the floor's.", '',
                  '| configuration | ours: max rate [Hz] | floor: max rate [Hz] | rate ratio | '
                  'ours: CPU/step at ref [ms] | floor: CPU/step at ref [ms] | CPU ratio at ref | '
                  'CPU ratio, median over rates | CPU ratio at each rate |',
                  '|---|---:|---:|---:|---:|---:|---:|---:|---|']
        for r in results['realtime_summary']:
            each = ', '.join(f'{k}: {v:.2f}' for k, v in r['cpu_ratio_by_rate'].items())
            lines.append(f"| {r['label']} | {r['ours_max_rate_hz']:.0f} | "
                         f"{r['floor_max_rate_hz']:.0f} | {_f(r['rate_ratio'], '.2f')} | "
                         f"{_f(r['ours_cpu_per_step_ms'])} | {_f(r['floor_cpu_per_step_ms'])} | "
                         f"{_f(r['cpu_ratio'], '.2f')} | {_f(r['cpu_ratio_median'], '.2f')} | "
                         f"{each} |")
        lines += ['', '### Every run', '',
                  'missed: timer slots without a step (rate x window - steps), the simulator\'s '
                  'and the stall probe\'s; overruns: ticks that started more than one period '
                  'late (the simulator\'s counter; the issue\'s target is < '
                  f"{100 * t['missed_fraction_max']:g} %).", '',
                  '| configuration | side | rate [Hz] | sustained | steps/s | missed | '
                  'machine missed | excess [%] | overruns [%] | machine overruns [%] | lost | '
                  'CPU/step [ms] | cores | other load [cores] | why |',
                  '|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|']
        for r in results['realtime']:
            if 'cpu_per_step_ms' in r and 'excess_missed_fraction' in r:
                verdict = 'yes' if r['passed'] else 'no'
                if r.get('superseded'):
                    verdict = 'no (retried)'
                lines.append(
                    f"| {r['label']} | {r['kind']} | {r['rate_hz']:.0f} | "
                    f"{verdict} | {r['achieved_rate_hz']:.1f} | "
                    f"{r['missed_ticks']:.0f} | {r['machine_missed_ticks']:.0f} | "
                    f"{100 * r['excess_missed_fraction']:.2f} | "
                    f"{_f(100 * r['overrun_fraction'], '.2f')} | "
                    f"{100 * r['machine_overrun_fraction']:.2f} | {r['lost']} | "
                    f"{r['cpu_per_step_ms']:.3f} | {r['cores']:.2f} | "
                    f"{r['other_load_cores']:.2f} | {r['reason']} |")
            else:
                lines.append(f"| {r['label']} | {r['kind']} | {r['rate_hz']:.0f} | no | - | - | "
                             f"- | - | - | - | - | - | - | - | {r['reason']} |")
    if results['latency']:
        lines += ['', '## Latency, real time at '
                  f"{DEFAULT_RATE:g} Hz (publish to publish, DDS source timestamps)", '',
                  f"Target: the estimate's p99 <= {t['latency_p99_ratio_max']:g} x the bare "
                  'relay\'s p99, both measured in the same run.', '',
                  '| layout | path | samples | p50 [ms] | p90 [ms] | p99 [ms] | max [ms] | '
                  'delivery to probe p50 [ms] | p99 ratio |',
                  '|---|---|---:|---:|---:|---:|---:|---:|---:|']
        for r in results['latency']:
            if not r.get('ok'):
                lines.append(f"| {r['layout']} | failed: {r.get('reason')} | - | - | - | - | - "
                             '| - | - |')
                continue
            for path, label in (('estimate', '/joint_states -> external_joint_torques'),
                                ('relay', '/joint_states -> bare relay')):
                st, dl = r[path], r[f'{path}_delivery']
                ratio = _f(r['p99_ratio'], '.2f') if path == 'estimate' else ''
                lines.append(f"| {r['layout']} | {label} | {st['count']} | {st['p50_ms']:.3f} | "
                             f"{st['p90_ms']:.3f} | {st['p99_ms']:.3f} | {st['max_ms']:.3f} | "
                             f"{dl['p50_ms']:.3f} | {ratio} |")
    if results['lockstep']:
        lines += ['', '## Lockstep throughput (paper_table1, 1 kHz)', '',
                  '| run | simulated [s] | × real time | steps/s | CPU/step [ms] | cores | '
                  'other load [cores] |', '|---|---:|---:|---:|---:|---:|---:|']
        for r in results['lockstep']:
            if r.get('ok'):
                lines.append(f"| {r['label']} | {r['duration_s']:g} | {r['x_real_time']:.3f} | "
                             f"{r['steps_per_s']:.0f} | {_f(r['cpu_per_step_ms'])} | "
                             f"{_f(r['cores'], '.2f')} | {_f(r['other_load_cores'], '.2f')} |")
            else:
                lines.append(f"| {r['label']} | {r['duration_s']:g} | failed: {r.get('reason')} "
                             '| - | - | - | - |')
    prof = results.get('profile')
    if prof and prof.get('ok'):
        b = prof['breakdown']
        tot = b['total_s']
        lines += ['', f"## Profile: composed container at {prof['rate_hz']:g} Hz (cProfile)", '',
                  'Where the time goes (cumulative times; see `profile_breakdown`):', '',
                  '| part | time [s] | share |', '|---|---:|---:|']
        for key, label in (('executor_s', 'rclpy executor: wait set, scheduling (outside '
                            'callbacks)'), ('take_s', 'taking messages (DDS read, '
                                                      'deserialization)'),
                           ('publish_s', 'publishing (serialization, DDS write)'),
                           ('numerics_s', 'our numerics (simulator, controller, observer, '
                                          'detector, wrench)'),
                           ('node_code_s', 'our node code (conversions, message fields)')):
            lines.append(f"| {label} | {b[key]:.3f} | {100 * b[key] / tot:.1f} % |")
        lines += ['', 'Own time by group:', '',
                  '| group | own time [s] | share |', '|---|---:|---:|']
        for g, v in prof['groups'].items():
            lines.append(f"| {g} | {v['own_s']:.3f} | {100 * v['share']:.1f} % |")
        lines += ['', '| function | group | calls | own [s] | cumulative [s] | share |',
                  '|---|---|---:|---:|---:|---:|']
        for r in prof['top']:
            lines.append(f"| `{r['function']}` | {r['group']} | {r['calls']} | "
                         f"{r['own_s']:.3f} | {r['cum_s']:.3f} | {100 * r['share']:.1f} % |")
    return '\n'.join(lines) + '\n'


def write_results(results: Dict[str, object], out: Path) -> Tuple[Path, Path]:
    """Write ``bench_ros.md`` and ``bench_ros.json`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / 'bench_ros.md', out / 'bench_ros.json'
    md.write_text(to_markdown(results))
    js.write_text(json.dumps(results, indent=2, ensure_ascii=False, default=str) + '\n')
    return md, js


# --- command line ----------------------------------------------------------------------------


def _rates(text: str) -> List[float]:
    try:
        rates = sorted(float(x) for x in text.split(',') if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: comma-separated rates in Hz') from None
    if not rates or any(not r > 0 for r in rates):
        raise argparse.ArgumentTypeError(f'{text!r}: positive rates expected')
    return rates


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bench_ros', description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/bench_ros', type=Path,
                    help='directory for bench_ros.md and bench_ros.json (default: '
                         'out/bench_ros)')
    ap.add_argument('--quick', action='store_true',
                    help='a smoke test (< 1 min): 250 Hz only, 1.5 s windows without warm-up, '
                         '1 s of lockstep through bringup, the latency of the 3-process layout, '
                         'no recorder configuration, no profile, no quiet wait')
    ap.add_argument('--sections',
                    help=f'comma-separated subset of {",".join(SECTIONS)} (default: all; '
                         '--quick: all but profile)')
    ap.add_argument('--configs',
                    help=f'real-time configurations, subset of {",".join(CONFIGS)} (default: '
                         'all; --quick: all but recorder)')
    ap.add_argument('--rates', type=_rates,
                    help='rates to try [Hz], comma-separated (default: '
                         + ','.join(f'{r:g}' for r in RATES) + ')')
    ap.add_argument('--window', type=float, help='measured window per run [s] (default 30)')
    ap.add_argument('--render', type=Path, metavar='JSON',
                    help='measure nothing: rewrite bench_ros.md next to this bench_ros.json '
                         '(recomputing the summaries)')
    ap.add_argument('--nice', type=int, default=-10,
                    help='niceness of the processes under test (ours and the floor alike) and '
                         'of this tool (default -10: the machine is shared; 0 for none)')
    ap.add_argument('--fifo', type=int, default=10,
                    help='run the processes under test (ours and the floor alike) at this '
                         'SCHED_FIFO priority, so that other users of a shared machine do not '
                         'preempt them (default 10; the stall probe runs 10 above; 0: the '
                         'normal policy)')
    ap.add_argument('--lockstep-duration', type=float,
                    help='simulated seconds per lockstep run (default 5)')
    return ap.parse_args(argv)


def _terminate(signum, frame) -> None:
    """SIGTERM: unwind like Ctrl-C (so that every started process is stopped)."""
    raise KeyboardInterrupt


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    if args.render:
        results = json.loads(args.render.read_text())
        results['realtime_summary'] = summarize_realtime(
            results['realtime'], results['settings']['reference_rate_hz'])
        md, js = write_results(results, args.render.parent)
        print(to_markdown(results))
        print(f'written: {md}, {js}')
        return 0
    sections = [x for x in args.sections.split(',') if x] if args.sections else \
        [x for x in SECTIONS if not (args.quick and x == 'profile')]
    configs = [x for x in args.configs.split(',') if x] if args.configs else \
        [x for x in CONFIGS if not (args.quick and x == 'recorder')]
    bad = [x for x in sections if x not in SECTIONS] + [x for x in configs if x not in CONFIGS]
    if bad:
        print(f'bench_ros: error: unknown section or configuration {bad}', file=sys.stderr)
        return 2
    if (args.window is not None and not args.window > 1.0) or \
            (args.lockstep_duration is not None and not args.lockstep_duration > 0):
        print('bench_ros: error: --window > 1 and --lockstep-duration > 0 expected',
              file=sys.stderr)
        return 2
    settings = Settings(args.quick, sections, configs, args.rates, args.window,
                        args.lockstep_duration)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    KEEP_LOGS['dir'] = args.out
    # Ctrl-C and SIGTERM end the run through the finally blocks (every process stopped), even
    # when started in the background (where SIGINT is ignored).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminate)
    niceness = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        try:
            # The processes under test inherit it (the floor's as ours); this tool too.
            os.setpriority(os.PRIO_PROCESS, 0, args.nice)
        except OSError as exc:
            print(f'bench_ros: warning: cannot set niceness {args.nice} ({exc}); running at '
                  f'{niceness}', file=sys.stderr)
        settings.nice = os.getpriority(os.PRIO_PROCESS, 0)
        SCHED['prefix'], settings.scheduling = fifo_prefix(args.fifo)
        SCHED['probe_priority'] = min(args.fifo + 10, 99) if SCHED['prefix'] else 10
        results = run_bench_ros(settings)
    finally:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except OSError:
            pass
    md, js = write_results(results, args.out)
    print()
    print(to_markdown(results))
    print(f'written: {md}, {js}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
