"""Supervising the children of a ``bringup`` run: start, watch, restart, stop.

Supervision: a child that dies is named with its pid and how it ended (``exited with status N``
or ``killed by signal SIGKILL``); bringup then stops everything and exits 1. With ``--restart``
it restarts the child instead (``restarted <name> (pid N)``), at most ``--max-restarts`` times
per child. A child that exits with status 2 refused its configuration (a bad parameter, an
unreadable or unsuitable robot description): it is never restarted, and bringup exits 2. What a
restart means for the others: a restarted simulator starts again from the initial state at
t = 0 (the observer and the controller see the stamps go back and start a new session, the
recorder records both sessions in one bag); a restarted observer re-initialises from the first
state it receives and re-converges (its estimates are missing meanwhile; the controller
compensates only with estimates younger than ``compensation_timeout``); while the controller
is down the simulator's command watchdog applies zero torque (or holds).

Order: with a recorder, it starts first, then the controller and the observer; the simulator
only once the recorder has subscribed to their topics (:class:`RecorderReady`, at most
:data:`RECORDER_READY_TIMEOUT`). Stopping (:func:`stop_all`): SIGINT to the simulator, then
the controller and the observer, the recorder last (given :data:`RECORDER_STOP_TIMEOUT` to
finish the file); SIGKILL for stragglers. :func:`check_bag` then reads the bag's summary.
SIGINT / SIGTERM to bringup end the run (:func:`supervise` installs the handlers). The
status line (:class:`Monitor`, once a second): sim time, state and estimate rates, RMS
estimation error over the last second, collision.
"""

import os
import re
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from ..core import params as P
from ..nodes.conversions import in_namespace
from ..errors import ParameterError
from ..nodes.live_node import is_loopback
from .options import BringupOptions
from .params import check_namespace, child_commands, LIVE, NODES, RECORDER

STOP_TIMEOUT = 2.5
#: The recorder gets longer to stop: it writes the last chunk, the summary and the footer [s].
RECORDER_STOP_TIMEOUT = 15.0
#: Topics of the controller and the observer the recorder must subscribe to before the
#: simulator starts (docs/ROS.md, "Recording and the report"), and how long to wait for that [s].
RECORDED_BEFORE_START = ('/effort_controller/commands', '/fto_observer/external_torque',
                         '/fto_observer/external_joint_torques', '/fto_observer/external_wrench',
                         '/fto_observer/collision')
RECORDER_READY_TIMEOUT = 30.0
#: ``--peer-recorder``: subscribers each of those topics must have before the simulator starts
#: (the recorder's; the simulator, which also takes the commands, is not started yet).
PEER_RECORDER_SUBSCRIBERS = {t: 1 for t in RECORDED_BEFORE_START}
#: Topics with one message per sample in lockstep (checked in the bag after the run).
PER_SAMPLE_TOPICS = ('/joint_states', '/almega_sim/true_disturbance', '/clock') + \
    RECORDED_BEFORE_START


class Child:
    """One child process with its output relayed line by line with a name prefix."""

    def __init__(self, name: str, cmd: List[str], env: Dict[str, str],
                 on_line: Optional[Callable[[str], None]] = None) -> None:
        self.name, self.cmd, self.env = name, cmd, env
        self.on_line = on_line
        self.proc: Optional[subprocess.Popen] = None
        self.restarts = 0
        self.start()

    def start(self) -> None:
        """Start (or restart) the process."""
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     text=True, bufsize=1)
        threading.Thread(target=self._relay, args=(self.proc,), daemon=True).start()

    def _relay(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            print(f'[{self.name}] {line.rstrip()}', flush=True)
            if self.on_line is not None:
                self.on_line(line)

    @property
    def pid(self) -> int:
        """Return the pid of the current process."""
        return self.proc.pid

    def poll(self) -> Optional[int]:
        """Return the exit code, or None while running."""
        return self.proc.poll()

    def stop(self, sig=signal.SIGINT) -> None:
        """Ask the process to stop."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)


class RecorderReady:
    """Follows the recorder's log to tell when it subscribes to every expected topic.

    The recorder logs ``recording <topic> [<type>] ...`` when it subscribes to a topic.

    Args:
        topics: The topics to wait for.
    """

    PATTERN = re.compile(r'\brecording (/\S+) \[')

    def __init__(self, topics: Sequence[str]) -> None:
        self.expected = set(topics)
        self.seen: set = set()
        self.event = threading.Event()

    def feed(self, line: str) -> None:
        """Take one line of the recorder's output (called from its relay thread)."""
        match = self.PATTERN.search(line)
        if match:
            self.seen.add(match.group(1))
            if self.expected <= self.seen:
                self.event.set()

    def wait(self, children: Dict[str, 'Child'], stopping: threading.Event,
             timeout: float) -> bool:
        """Wait until the recorder subscribes to every expected topic.

        Args:
            children: The children started so far (the wait ends if one exits).
            stopping: Set by SIGINT/SIGTERM (ends the wait).
            timeout: Give up after this long [s] (then the run starts anyway, with a warning).

        Returns:
            True when the recorder is ready.
        """
        start = time.monotonic()
        while not self.event.wait(0.05):
            if (stopping.is_set() or time.monotonic() - start > timeout
                    or any(c.poll() is not None for c in children.values())):
                missing = sorted(self.expected - self.seen)
                if not stopping.is_set():
                    print(f'[bringup] WARNING: the recorder has not subscribed to {missing} '
                          f'after {time.monotonic() - start:.1f} s; starting the simulator '
                          'anyway (the bag may miss their first messages)', flush=True)
                return False
        print(f'[bringup] recorder subscribed to {len(self.expected)} topics in '
              f'{time.monotonic() - start:.1f} s; starting {P.SIM}', flush=True)
        return True


def wait_peer_recorder(namespace: str, children: Dict[str, 'Child'],
                       stopping: threading.Event, timeout: float) -> bool:
    """``--peer-recorder``: wait until the graph shows the other host's recorder (and observer)
    subscribed to :data:`PEER_RECORDER_SUBSCRIBERS`, as :class:`RecorderReady` does for a local
    recorder from its log (discovery across machines takes longer than on one, the more so on
    a loaded one: without this wait the bag missed the first commands).

    Returns:
        True when they are; False after ``timeout`` [s] (a warning: the run starts anyway), on
        SIGINT, or when a child exits.
    """
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bringup_peer_wait', context=context)
    expected = {in_namespace(t, namespace): n for t, n in PEER_RECORDER_SUBSCRIBERS.items()}
    start = time.monotonic()
    try:
        while True:
            missing = {t: n for t, n in expected.items() if node.count_subscribers(t) < n}
            if not missing:
                print(f'[bringup] the peer recorder subscribes to {len(expected)} topics after '
                      f'{time.monotonic() - start:.1f} s; starting {P.SIM}', flush=True)
                return True
            if (stopping.is_set() or time.monotonic() - start > timeout
                    or any(c.poll() is not None for c in children.values())):
                if not stopping.is_set():
                    print(f'[bringup] WARNING: after {time.monotonic() - start:.1f} s these '
                          f'topics lack the peer recorder\'s subscription: {sorted(missing)}; '
                          'starting the simulator anyway (the bag may miss their first '
                          'messages)', flush=True)
                return False
            time.sleep(0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


class Monitor:
    """Status-line figures from the topics (rclpy node ``bringup_monitor``, raw-free)."""

    def __init__(self, namespace: str = '') -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool

        from ..nodes.qos import STATE_QOS
        rclpy.init(args=[])
        self.rclpy = rclpy
        self.node = Node('bringup_monitor', namespace=namespace or '/')
        self.truth: Dict[int, list] = {}
        self.sq_err = 0.0
        self.count_err = 0
        self.states = 0
        self.estimates = 0
        self.sim_time = 0.0
        self.collision = False
        self.node.create_subscription(JointState, 'almega_sim/true_disturbance',
                                      self.on_truth, STATE_QOS)
        self.node.create_subscription(JointState, 'fto_observer/external_joint_torques',
                                      self.on_estimate, STATE_QOS)
        self.node.create_subscription(Bool, 'fto_observer/collision', self.on_collision,
                                      STATE_QOS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001  (shutdown races end the thread quietly)
            pass

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_truth(self, msg) -> None:
        """Keep the true disturbance by stamp (forgotten when the simulator restarts)."""
        ns = self._ns(msg)
        if ns < self.sim_time * 1e9 - 0.5e9:  # stamps went back: a new session
            self.truth.clear()
        self.truth[ns] = list(msg.effort)
        self.states += 1
        self.sim_time = ns / 1e9
        if len(self.truth) > 5000:
            for k in sorted(self.truth)[:2500]:
                del self.truth[k]

    def on_estimate(self, msg) -> None:
        """Accumulate the squared error of the estimate against the truth of its stamp."""
        self.estimates += 1
        truth = self.truth.pop(self._ns(msg), None)
        if truth is not None and len(truth) == len(msg.effort):
            self.sq_err += sum((a - b) ** 2 for a, b in zip(msg.effort, truth)) / len(truth)
            self.count_err += 1

    def on_collision(self, msg) -> None:
        """Track the collision flag."""
        self.collision = msg.data

    def line(self, dt: float) -> str:
        """Return the status line for the last ``dt`` seconds and reset the counters."""
        rms = (self.sq_err / self.count_err) ** 0.5 if self.count_err else float('nan')
        text = (f'[bringup] sim t={self.sim_time:8.3f} s  states {self.states / dt:7.1f}/s  '
                f'estimates {self.estimates / dt:7.1f}/s  rms err {rms:.4g} N·m  '
                f'collision {"YES" if self.collision else "no"}')
        self.states = self.estimates = self.count_err = 0
        self.sq_err = 0.0
        return text

    def close(self) -> None:
        """Stop the monitor node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def describe_exit(code: int) -> str:
    """Return how a child ended: ``exited with status N`` or ``killed by signal NAME (N)``."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f'signal {-code}'
        return f'killed by signal {name} ({-code})'
    return f'exited with status {code}'


class SimCounts:
    """Follows the simulator's output for its ``final counts: ...`` line (the last one wins).

    Attributes:
        values: ``{counter: value}`` of the last such line (empty until one arrives).
    """

    PATTERN = re.compile(r'final counts: (.*)$')

    def __init__(self) -> None:
        self.values: Dict[str, str] = {}

    def feed(self, line: str) -> None:
        """Take one line of the simulator's output (called from its relay thread)."""
        match = self.PATTERN.search(line.rstrip())
        if match:
            self.values = dict(item.split('=', 1) for item in match.group(1).split()
                               if '=' in item)

    @property
    def states_published(self) -> Optional[int]:
        """Return the simulator's ``states_published`` (None before its final line)."""
        value = self.values.get('states_published')
        return int(value) if value is not None else None


def check_bag(path: Path, lockstep: bool = False,
              published: Optional[int] = None, namespace: str = '') -> bool:
    """Print what the recorded bag holds; return whether it was finished (has its summary).

    Reads only the footer and the summary (mcap's seeking reader), so it is quick on any size.
    In lockstep every state has one message on each topic of :data:`PER_SAMPLE_TOPICS`: with
    the simulator's ``published`` count, each topic's recorded count is compared with it and
    the line says ``published = recorded`` or names every topic that differs (a warning,
    which does not change the result); without it, with the ``/joint_states`` count.

    Args:
        path: The ``--record`` file.
        lockstep: Whether the run was lockstep (check the per-sample counts).
        published: States the simulator published (its final counts), if known.
        namespace: The system's namespace (``bringup --namespace``).

    Returns:
        True when the file has a summary with a Statistics record (the recorder closed it).
    """
    from mcap.reader import make_reader
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except Exception as exc:  # noqa: BLE001  (mcap raises assorted errors on a bad file)
        summary, why = None, f'{type(exc).__name__}: {exc}'
    else:
        why = 'no summary'
    if summary is None or summary.statistics is None:
        print(f'[bringup] WARNING: {path} is incomplete ({why}): the recorder did not finish '
              'it; `report` reads what it holds', flush=True)
        return False
    st = summary.statistics
    print(f'[bringup] recorded {path}: {st.message_count} messages on {st.channel_count} '
          f'topics in {st.chunk_count} chunks, {path.stat().st_size / 1e6:.2f} MB, complete',
          flush=True)
    if lockstep:
        counts = {c.topic: st.channel_message_counts.get(cid, 0)
                  for cid, c in summary.channels.items()}
        topics = [in_namespace(t, namespace) for t in PER_SAMPLE_TOPICS]
        states = counts.get(topics[0], 0) if published is None else published
        what = 'states published' if published is not None else 'states recorded'
        short = {t: counts.get(t, 0) for t in topics if counts.get(t, 0) != states}
        if short:
            print(f'[bringup] WARNING: {states} {what} but '
                  + ', '.join(f'{t} ({n})' for t, n in short.items())
                  + ' recorded', flush=True)
        elif published is not None:
            print(f'[bringup] published = recorded: {states} messages on each of the '
                  f'{len(PER_SAMPLE_TOPICS)} per-sample topics', flush=True)
    return True


def supervise(options: BringupOptions, cmds: Dict[str, List[str]], env: Dict[str, str],
              sim_counts: Optional[SimCounts] = None) -> int:
    """Start the children, print the status, stop everything; return the exit status.

    ``sim_counts`` (if given) follows the simulator's output for its final counts."""
    stopping = threading.Event()

    def on_signal(signum, frame):
        stopping.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    children = {}
    if LIVE[0] in cmds:  # first: a client sees the system from its first message
        children[LIVE[0]] = Child(LIVE[0], cmds[LIVE[0]], env)
    if RECORDER[0] in cmds:
        # The recorder first, then the nodes whose topics it must record from their first
        # message; the simulator (whose first state starts the data flow) only once the
        # recorder subscribes to every one of their topics. The simulator's own topics are
        # covered by its start handshake (see recording_start_params).
        namespace = options.namespace
        ready = RecorderReady([in_namespace(t, namespace) for t in RECORDED_BEFORE_START])
        children[RECORDER[0]] = Child(RECORDER[0], cmds[RECORDER[0]], env, ready.feed)
        for name in (P.CONTROLLER, P.OBSERVER):
            if name in cmds:
                children[name] = Child(name, cmds[name], env)
        if P.SIM in cmds:  # (with --only, the simulator may run on another host)
            ready.wait(children, stopping, RECORDER_READY_TIMEOUT)
    elif options.peer_recorder and P.SIM in cmds:
        for name in (P.CONTROLLER, P.OBSERVER):
            if name in cmds:
                children[name] = Child(name, cmds[name], env)
        wait_peer_recorder(options.namespace, children, stopping,
                           RECORDER_READY_TIMEOUT)
    for name in NODES:
        if name in cmds and name not in children and not stopping.is_set():
            feed = sim_counts.feed if name == P.SIM and sim_counts is not None else None
            children[name] = Child(name, cmds[name], env, feed)
    monitor = None if options.no_status else Monitor(options.namespace)
    started = ', '.join(f'{c.name} (pid {c.proc.pid})' for c in children.values())
    print(f'[bringup] started {started}; mode {options.mode}; '
          f'domain {env.get("ROS_DOMAIN_ID", "0")}', flush=True)
    code = 0
    t0 = time.monotonic()
    last = t0
    try:
        while not stopping.is_set():
            time.sleep(0.05)
            if stopping.is_set():  # a Ctrl-C reaches the children too: not a death
                break
            now = time.monotonic()
            if options.mode == 'realtime' and options.duration and now - t0 >= options.duration:
                break
            dead = [(c, c.poll()) for c in children.values() if c.poll() is not None]
            if dead:
                child, rc = dead[0]
                if child.name == P.SIM and rc == 0 and options.mode == 'lockstep':
                    print('[bringup] lockstep run complete', flush=True)
                    break
                what = f'{child.name} (pid {child.pid}) {describe_exit(rc)}'
                if rc == 2:
                    print(f'[bringup] {what}: it refused its configuration (see its message '
                          'above); stopping everything', flush=True)
                    code = 2
                    break
                if options.restart and child.restarts < options.max_restarts:
                    child.restarts += 1
                    child.start()
                    print(f'[bringup] {what}; restarted {child.name} (pid {child.pid}) '
                          f'(restart {child.restarts} of at most {options.max_restarts})',
                          flush=True)
                    continue
                if options.restart:
                    what += f' after {child.restarts} restarts (--max-restarts)'
                print(f'[bringup] {what}; stopping everything', flush=True)
                code = 1
                break
            if monitor is not None and now - last >= 1.0:
                print(monitor.line(now - last), flush=True)
                last = now
    finally:
        stop_all(children)
        if monitor is not None:
            monitor.close()
    return code


def run_system(options: BringupOptions) -> int:
    """Run the system of ``options``: the children, their supervision, the bag check.

    The options are checked before any child starts. Discovery is limited to this machine
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the caller set the variable; with
    ``domain_id`` every child (and this process, for the status line) gets that
    ``ROS_DOMAIN_ID``.

    Returns:
        The exit status (``bringup``'s): 0 after a stop or a complete lockstep run, 1 when a
        child died (beyond ``max_restarts``) or the bag was left unfinished, 2 when a child
        refused its configuration.

    Raises:
        ParameterError: An invalid option (domain id, ``max_restarts``, namespace, ``live``,
            ``record`` with ``peer_recorder``, a parameter's path).
    """
    options = replace(options, namespace=check_namespace(options.namespace))
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if options.domain_id is not None:
        if not 0 <= options.domain_id <= 232:
            raise ParameterError('--domain-id', options.domain_id, '0..232')
        env['ROS_DOMAIN_ID'] = str(options.domain_id)
    if options.max_restarts < 0:
        raise ParameterError('--max-restarts', options.max_restarts, 'an integer >= 0')
    env['PYTHONUNBUFFERED'] = '1'
    if options.peer_recorder and options.record:
        raise ParameterError('--peer-recorder', True, 'either --record (the recorder runs '
                             'here) or --peer-recorder (it runs on the other host)')
    if options.live is not None and not is_loopback(options.live_host):
        print(f'[bringup] WARNING: the live view listens on {options.live_host}:'
              f'{options.live}: every topic of this system is readable from the network, '
              'without authentication', flush=True)
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')
                       if k in env})
    sim_counts = SimCounts()
    with tempfile.TemporaryDirectory(prefix='almega_bringup_') as workdir:
        code = supervise(options, child_commands(options, workdir), env, sim_counts)
    if (options.record and not check_bag(Path(options.record), options.mode == 'lockstep',
                                         sim_counts.states_published, options.namespace)
            and code == 0):
        code = 1
    return code


def stop_all(children: Dict[str, Child]) -> None:
    """SIGINT the simulator first (so the others do not see it starve), then the controller
    and observer, the recorder and the live view last (so they show the end); SIGKILL
    stragglers.

    Prints one line with how each child ended and how long the stop took.
    """
    t0 = time.monotonic()
    order = [[children[n] for n in (P.SIM,) if n in children],
             [children[n] for n in (P.CONTROLLER, P.OBSERVER) if n in children],
             [children[n] for n in (RECORDER[0], LIVE[0]) if n in children]]
    for group, timeout in zip(order, (STOP_TIMEOUT, STOP_TIMEOUT, RECORDER_STOP_TIMEOUT)):
        for child in group:
            child.stop(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for child in group:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f'[bringup] {child.name} did not stop in {timeout} s: killing',
                      flush=True)
                child.proc.kill()
                child.proc.wait()
    if children:
        ended = ', '.join(f'{c.name} {c.proc.returncode}' for c in children.values())
        print(f'[bringup] stopped every child in {time.monotonic() - t0:.2f} s '
              f'(exit codes: {ended})', flush=True)


__all__ = ['Child', 'Monitor', 'PEER_RECORDER_SUBSCRIBERS', 'PER_SAMPLE_TOPICS',
           'RECORDED_BEFORE_START', 'wait_peer_recorder',
           'RECORDER_READY_TIMEOUT', 'RECORDER_STOP_TIMEOUT', 'RecorderReady', 'STOP_TIMEOUT',
           'SimCounts', 'check_bag', 'describe_exit', 'run_system', 'stop_all', 'supervise']
