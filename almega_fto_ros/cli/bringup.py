"""``bringup``: the plain-Python startup script (there is no ``launch`` here).

Starts ``almega_sim``, ``effort_controller`` and ``fto_observer`` (and with ``--record`` the
``mcap_recorder``) as child processes with the system params file and a scenario, prefixes each
child's output with its name, prints a one-line status every second (sim time, state and
estimate rates, RMS estimation error over the last second, collision), and stops everything
cleanly on Ctrl-C / SIGTERM, after ``--duration``, or when a child dies. In lockstep mode the
simulator ends the run when the scenario's duration is reached.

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

Exit status: 0 after Ctrl-C / SIGTERM / ``--duration`` / a complete lockstep run; 1 when a child
died (without ``--restart``, or beyond ``--max-restarts``) or the bag was left unfinished; 2 on a
configuration error (refused before any child starts, or reported by a child with status 2).

Children are started from argument lists (never through a shell). Discovery is limited to
this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the caller set the variable.
File paths given as parameters are checked before any child starts: a ``urdf_path`` that is
not a readable file, a ``--record`` path that exists (without ``--overwrite``), is a directory
or cannot be created are refused with one line naming the parameter (exit status 2).

Recording (``--record PATH``): the recorder starts first, then the controller and the
observer; the simulator only once the recorder has subscribed to their topics, and its first
state waits for the recorder's ``/joint_states`` subscription too (``wait_subscribers`` + 1,
``start_settle`` >= 2 s), so the bag holds every sample from the first (about 2 s more
start-up). The bag is self-describing: its ``almega_fto_ros`` Metadata record holds the
scenario, the mode, the rate and the merged parameters of the three nodes (see
:data:`METADATA_KEYS`), from which ``report`` rebuilds the reference and the events. The
recorder is stopped last and given :data:`RECORDER_STOP_TIMEOUT` to finish the file; bringup
then checks the bag's summary (exit status 1 if the bag was left unfinished) and, in lockstep,
that every per-sample topic has one message per state.

Examples::

    bringup                                   # paper scenario, real time, until Ctrl-C
    bringup --mode lockstep --duration 5 --record out/run.mcap
    bringup --scenario collision --rate 500 --domain-id 42
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import yaml

from .. import __version__
from ..core import params as P
from ..core.scenario import SYSTEM_FILE, parse_override, scenario_path
from ..errors import AlmegaFtoError, ParameterError, ScenarioError
from ..resources import config_path, resolve_package_uri

NODES = {
    P.SIM: 'almega_fto_ros.nodes.sim_node',
    P.CONTROLLER: 'almega_fto_ros.nodes.controller_node',
    P.OBSERVER: 'almega_fto_ros.nodes.observer_node',
}
RECORDER = ('mcap_recorder', 'almega_fto_ros.nodes.recorder_node')
STOP_TIMEOUT = 2.5
#: The recorder gets longer to stop: it writes the last chunk, the summary and the footer [s].
RECORDER_STOP_TIMEOUT = 15.0
#: Recorder discovery period under bringup [s] (the node's default is 0.5 s).
RECORD_DISCOVERY_PERIOD = 0.1
#: Smallest simulator start_settle with --record [s]: many recorder discovery periods, and
#: time for the recorder's subscriptions to match on the publisher side (DDS discovery here
#: has second-long hiccups while processes start on two cores).
RECORD_START_SETTLE = 2.0
#: Topics of the controller and the observer the recorder must subscribe to before the
#: simulator starts (INTERFACES.md), and how long to wait for that [s].
RECORDED_BEFORE_START = ('/effort_controller/commands', '/fto_observer/external_torque',
                         '/fto_observer/external_joint_torques', '/fto_observer/external_wrench',
                         '/fto_observer/collision')
RECORDER_READY_TIMEOUT = 30.0
#: Topics with one message per sample in lockstep (checked in the bag after the run).
PER_SAMPLE_TOPICS = ('/joint_states', '/almega_sim/true_disturbance', '/clock') + \
    RECORDED_BEFORE_START
#: Keys of the ``almega_fto_ros`` Metadata record of a ``--record`` bag (read by ``report``):
#: scenario name and file, system params file, run mode, rate [Hz], --duration [s] (0: until
#: stopped), primary observer form, the merged params of the three nodes (YAML), the writer.
METADATA_KEYS = ('scenario', 'scenario_file', 'system_params_file', 'mode', 'rate_hz',
                 'duration', 'observer', 'params_yaml', 'created_by')
#: Default real-time rate [Hz]: what three rclpy processes sustain on two cores with margin
#: (README, "Rates and CPU"); lockstep runs at the params file's rate (1 kHz).
REALTIME_RATE = 250.0
#: Default ``--max-restarts``: restarts per child before bringup gives up.
MAX_RESTARTS = 10


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='paper_table1',
                    help='packaged scenario name or params file (default: paper_table1)')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE',
                    help='params file layered over the scenario (repeatable; later wins), '
                         'e.g. the output of identify or calibrate')
    ap.add_argument('--system-file',
                    help='system params file under the scenario (default: the packaged one)')
    ap.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    ap.add_argument('--rate', type=float,
                    help=f'control rate [Hz] (default: {REALTIME_RATE:g} in real time, the '
                         'params file in lockstep)')
    ap.add_argument('--duration', type=float, default=0.0,
                    help='stop after this long [s] (real time: wall clock; lockstep: sim '
                         'time, default the scenario duration); 0 = until Ctrl-C')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID for every node')
    ap.add_argument('--record', metavar='PATH',
                    help='record every topic to this MCAP file (self-describing: '
                         'report PATH scores it)')
    ap.add_argument('--overwrite', action='store_true', help='let --record replace a file')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter, e.g. fto_observer.alpha=0.8')
    ap.add_argument('--restart', action='store_true', help='restart a child that dies')
    ap.add_argument('--max-restarts', type=int, default=MAX_RESTARTS, metavar='N',
                    help='with --restart, give up (exit 1) when one child died more than N '
                         f'times (default {MAX_RESTARTS})')
    ap.add_argument('--no-status', action='store_true',
                    help='no status line (saves the monitor subscriptions)')
    return ap.parse_args(argv)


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


class Monitor:
    """Status-line figures from the topics (rclpy node ``bringup_monitor``, raw-free)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool

        from ..nodes.common import STATE_QOS
        rclpy.init(args=[])
        self.rclpy = rclpy
        self.node = Node('bringup_monitor')
        self.truth: Dict[int, list] = {}
        self.sq_err = 0.0
        self.count_err = 0
        self.states = 0
        self.estimates = 0
        self.sim_time = 0.0
        self.collision = False
        self.node.create_subscription(JointState, '/almega_sim/true_disturbance',
                                      self.on_truth, STATE_QOS)
        self.node.create_subscription(JointState, '/fto_observer/external_joint_torques',
                                      self.on_estimate, STATE_QOS)
        self.node.create_subscription(Bool, '/fto_observer/collision', self.on_collision,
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


class NoAliasDumper(yaml.SafeDumper):
    """A safe YAML dumper that writes a value given to several nodes out each time.

    ``yaml.safe_dump`` writes a list object used twice (``--set /**.joint_names=[...]`` gives
    every node the same list) as an anchor and an alias, which rcl's params-file parser refuses
    ("Will not support aliasing"): every child would fail to start.
    """

    def ignore_aliases(self, data) -> bool:
        """Never use anchors and aliases."""
        return True


def _schema_default(node: str, name: str):
    """Return the schema default of parameter ``name`` of ``node``."""
    return next(s.default for s in P.SCHEMA[node] if s.name == name)


def _explicit(sets: List[str], node: str) -> set:
    """Return the parameter names that ``--set`` gives ``node`` (directly or via ``/**``)."""
    names = set()
    for text in sets:
        target, name, _ = parse_override(text)
        if target in (node, '/**'):
            names.add(name)
    return names


def recording_start_params(sim_values: Dict[str, object], sets: List[str]) -> None:
    """Make the simulator wait for the recorder before its first state (in place).

    The recorder subscribes to a topic only once it has a publisher, so it cannot be ready
    before the nodes exist; what guarantees that the bag holds every sample is the simulator's
    start handshake. With ``--record``, unless ``--set`` gives them:

    - ``wait_subscribers`` is the configured value + 1 (the recorder is one more
      ``/joint_states`` subscriber), so the first state waits for the recorder;
    - ``start_settle`` is at least :data:`RECORD_START_SETTLE`, several recorder discovery
      periods, so that the recorder's subscriptions to the other topics (found in the same or
      the next discovery pass) are matched too.

    An explicit ``wait_subscribers`` below that count is kept, with a warning on stderr.

    Args:
        sim_values: ``almega_sim``'s merged parameters (modified).
        sets: The ``--set`` texts.
    """
    from ..nodes.sim_node import EXTRA  # the node's own defaults (imports rclpy)
    defaults = {s.name: s.default for s in EXTRA}
    explicit = _explicit(sets, P.SIM)
    base = int(sim_values.get('wait_subscribers', defaults['wait_subscribers']))
    if 'wait_subscribers' not in explicit:
        sim_values['wait_subscribers'] = base + 1
    elif base < defaults['wait_subscribers'] + 1:
        print(f'bringup: warning: --record with almega_sim.wait_subscribers={base}: the '
              'simulator may start before the recorder subscribed to /joint_states and the '
              f'bag miss the first samples (with --record the default is '
              f'{defaults["wait_subscribers"] + 1})', file=sys.stderr, flush=True)
    if 'start_settle' not in explicit:
        sim_values['start_settle'] = max(
            float(sim_values.get('start_settle', defaults['start_settle'])), RECORD_START_SETTLE)


def recorder_params(args: argparse.Namespace, merged: Dict[str, dict], scenario: str,
                    system: str) -> Dict[str, object]:
    """Return the ``mcap_recorder`` parameters of a ``--record`` run.

    The bag is made self-describing: its ``almega_fto_ros`` Metadata record gets the keys of
    :data:`METADATA_KEYS`, among them ``params_yaml``, the merged parameters of the three nodes
    exactly as they were given (ROS params-file YAML), from which ``report`` rebuilds the
    reference, the events and the primary observer.

    Args:
        args: The command line.
        merged: ``{node: {'ros__parameters': values}}`` of the three nodes.
        scenario: The scenario file.
        system: The system params file.

    Returns:
        The recorder's parameters (``output``, ``overwrite``, ``discovery_period``,
        ``metadata`` as ``key=value`` strings).

    Raises:
        ParameterError: The output exists and ``--overwrite`` was not given.
    """
    path = Path(args.record)
    if path.is_dir():
        raise ParameterError('--record', str(path), 'a file path, not a directory')
    if path.exists() and not args.overwrite:
        raise ParameterError('--record', str(path), 'a path that does not exist yet '
                             '(or --overwrite)')
    blocking = next((p for p in path.parents if p.exists()), None)
    if blocking is not None and not blocking.is_dir():
        raise ParameterError('--record', str(path), f'a file in a directory ({blocking} is '
                             'not a directory)')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError('--record', str(path), 'a file in a directory that exists or can '
                             f'be created ({exc.strerror}: {exc.filename})') from None
    nodes = {node: merged[node] for node in NODES}
    sim = merged[P.SIM]['ros__parameters']
    observer = merged[P.OBSERVER]['ros__parameters'].get(
        'observer', _schema_default(P.OBSERVER, 'observer'))
    metadata = {
        'scenario': Path(scenario).stem,
        'scenario_file': str(scenario),
        'system_params_file': str(system),
        'mode': args.mode,
        'rate_hz': repr(float(sim.get('rate_hz', _schema_default(P.SIM, 'rate_hz')))),
        'duration': repr(float(args.duration)),
        'observer': str(observer),
        'params_yaml': yaml.dump(nodes, Dumper=NoAliasDumper, sort_keys=True),
        'created_by': f'bringup (almega_fto_ros {__version__})',
    }
    return {'output': str(path), 'overwrite': bool(args.overwrite),
            'discovery_period': RECORD_DISCOVERY_PERIOD,
            'metadata': [f'{key}={value}' for key, value in metadata.items()]}


def check_paths(merged: Dict[str, dict]) -> None:
    """Refuse a ``urdf_path`` that is not a readable file, before any child starts.

    Args:
        merged: ``{node: {'ros__parameters': values}}`` of the nodes.

    Raises:
        ParameterError: Naming the node's parameter and the path.
    """
    for node, section in merged.items():
        path = section['ros__parameters'].get('urdf_path')
        if not path or section['ros__parameters'].get('robot_description'):
            continue  # robot_description wins over urdf_path (core.scenario.build_model)
        if not isinstance(path, str):
            raise ParameterError(f'{node}.urdf_path', path, 'a file path (string)')
        try:
            path = resolve_package_uri(path)
        except ScenarioError as exc:
            raise ParameterError(f'{node}.urdf_path', path, str(exc)) from None
        if not os.path.isfile(path) or not os.access(path, os.R_OK):
            why = 'no such file' if not os.path.exists(path) else 'not a readable file'
            raise ParameterError(f'{node}.urdf_path', path, f'a readable URDF file ({why})')


def describe_exit(code: int) -> str:
    """Return how a child ended: ``exited with status N`` or ``killed by signal NAME (N)``."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f'signal {-code}'
        return f'killed by signal {name} ({-code})'
    return f'exited with status {code}'


def child_commands(args: argparse.Namespace, workdir: str) -> Dict[str, List[str]]:
    """Return the command line of every child (writes an overrides file into workdir)."""
    system = args.system_file or str(config_path(SYSTEM_FILE))
    scenario = str(scenario_path(args.scenario))
    for extra in args.params_file:
        if not os.path.isfile(extra):
            raise ParameterError('--params-file', extra, 'an existing params file')
    per_node: Dict[str, Dict[str, object]] = {node: {} for node in NODES}
    rate = args.rate or (REALTIME_RATE if args.mode == 'realtime' else None)
    for node in NODES:
        per_node[node]['mode'] = args.mode
        if rate:
            per_node[node]['rate_hz'] = float(rate)
    if args.mode == 'lockstep' and args.duration:
        per_node[P.SIM]['duration'] = float(args.duration)
    for text in args.set:
        node, name, value = parse_override(text)
        targets = NODES if node == '/**' else [node]
        for t in targets:
            per_node[t][name] = value
    # One merged params file per run: rcl keeps a parameter's first value when a later params
    # file gives it another type (a per-joint list over a scalar), and `-p name:=value` loses
    # to params files here; merging ourselves gives "later wins" for every value.
    merged = {}
    for node in NODES:
        values = P.node_params([system, scenario, *args.params_file], node, per_node[node])
        merged[node] = {'ros__parameters': values}
    check_paths(merged)
    if args.record:
        # The recorder's own section (output, discovery, the self-describing metadata) goes
        # into the same file: a YAML string array carries multi-line values intact, a `-p`
        # argument would not (and loses to --params-file anyway).
        recording_start_params(merged[P.SIM]['ros__parameters'], args.set)
        merged[RECORDER[0]] = {'ros__parameters': recorder_params(args, merged, scenario,
                                                                  system)}
    params_file = os.path.join(workdir, 'params.yaml')
    with open(params_file, 'w') as f:
        yaml.dump(merged, f, Dumper=NoAliasDumper)
    cmds = {node: [sys.executable, '-m', module, '--ros-args', '--params-file', params_file]
            for node, module in NODES.items()}
    if args.record:
        cmds[RECORDER[0]] = [sys.executable, '-m', RECORDER[1], '--ros-args',
                             '--params-file', params_file]
    return cmds


def run(args: argparse.Namespace) -> int:
    """Run the system; return the exit status."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            raise ParameterError('--domain-id', args.domain_id, '0..232')
        env['ROS_DOMAIN_ID'] = str(args.domain_id)
    if args.max_restarts < 0:
        raise ParameterError('--max-restarts', args.max_restarts, 'an integer >= 0')
    env['PYTHONUNBUFFERED'] = '1'
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')
                       if k in env})
    with tempfile.TemporaryDirectory(prefix='almega_bringup_') as workdir:
        code = supervise(args, child_commands(args, workdir), env)
    if args.record and not check_bag(Path(args.record), args.mode == 'lockstep') and code == 0:
        code = 1
    return code


def check_bag(path: Path, lockstep: bool = False) -> bool:
    """Print what the recorded bag holds; return whether it was finished (has its summary).

    Reads only the footer and the summary (mcap's seeking reader), so it is quick on any size.
    In lockstep every sample has one message on each topic of :data:`PER_SAMPLE_TOPICS`; a
    topic with fewer messages than ``/joint_states`` is named in a warning (the recorder
    matched it late), which does not change the result.

    Args:
        path: The ``--record`` file.
        lockstep: Whether the run was lockstep (check the per-sample counts).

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
        states = counts.get('/joint_states', 0)
        short = {t: counts.get(t, 0) for t in PER_SAMPLE_TOPICS if counts.get(t, 0) < states}
        if short:
            print(f'[bringup] WARNING: {path} has {states} states but fewer messages on '
                  + ', '.join(f'{t} ({n})' for t, n in short.items())
                  + ': the recorder matched them late', flush=True)
    return True


def supervise(args: argparse.Namespace, cmds: Dict[str, List[str]], env: Dict[str, str]) -> int:
    """Start the children, print the status, stop everything; return the exit status."""
    stopping = threading.Event()

    def on_signal(signum, frame):
        stopping.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    children = {}
    if RECORDER[0] in cmds:
        # The recorder first, then the nodes whose topics it must record from their first
        # message; the simulator (whose first state starts the data flow) only once the
        # recorder subscribes to every one of their topics. The simulator's own topics are
        # covered by its start handshake (see recording_start_params).
        ready = RecorderReady(RECORDED_BEFORE_START)
        children[RECORDER[0]] = Child(RECORDER[0], cmds[RECORDER[0]], env, ready.feed)
        for name in (P.CONTROLLER, P.OBSERVER):
            children[name] = Child(name, cmds[name], env)
        ready.wait(children, stopping, RECORDER_READY_TIMEOUT)
    for name in NODES:
        if name not in children and not stopping.is_set():
            children[name] = Child(name, cmds[name], env)
    monitor = None if args.no_status else Monitor()
    started = ', '.join(f'{c.name} (pid {c.proc.pid})' for c in children.values())
    print(f'[bringup] started {started}; mode {args.mode}; '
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
            if args.mode == 'realtime' and args.duration and now - t0 >= args.duration:
                break
            dead = [(c, c.poll()) for c in children.values() if c.poll() is not None]
            if dead:
                child, rc = dead[0]
                if child.name == P.SIM and rc == 0 and args.mode == 'lockstep':
                    print('[bringup] lockstep run complete', flush=True)
                    break
                what = f'{child.name} (pid {child.pid}) {describe_exit(rc)}'
                if rc == 2:
                    print(f'[bringup] {what}: it refused its configuration (see its message '
                          'above); stopping everything', flush=True)
                    code = 2
                    break
                if args.restart and child.restarts < args.max_restarts:
                    child.restarts += 1
                    child.start()
                    print(f'[bringup] {what}; restarted {child.name} (pid {child.pid}) '
                          f'(restart {child.restarts} of at most {args.max_restarts})',
                          flush=True)
                    continue
                if args.restart:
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


def stop_all(children: Dict[str, Child]) -> None:
    """SIGINT the simulator first (so the others do not see it starve), then the controller
    and observer, the recorder last (so it records to the end); SIGKILL stragglers.

    Prints one line with how each child ended and how long the stop took.
    """
    t0 = time.monotonic()
    order = [[children[n] for n in (P.SIM,) if n in children],
             [children[n] for n in (P.CONTROLLER, P.OBSERVER) if n in children],
             [children[n] for n in (RECORDER[0],) if n in children]]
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


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    try:
        return run(args)
    except AlmegaFtoError as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
