"""Supervising the children of a ``bringup`` run: start, watch, restart, stop.

Supervision: a child that dies is named with its pid and how it ended (``exited with status N``
or ``killed by signal SIGKILL``); bringup then stops everything and exits 1. With ``--restart``
it restarts the child instead (``restarted <name> (pid N)``), at most ``--max-restarts`` times
per child; a restarted recorder cannot go on with the killed one's file (it stopped mid-chunk),
so it records into ``<stem>.restart<k>.mcap`` beside it (:func:`restart_recorder`, said in the
restart line); the earlier files are reported unfinished after the run, the last one decides
the exit status. A child that exits with status 2 refused its configuration (a bad parameter, an
unreadable or unsuitable robot description): it is never restarted, and bringup exits 2. What a
restart means for the others: a restarted simulator starts again from the initial state at
t = 0 (the observer and the controller see the stamps go back and start a new session, the
recorder records both sessions in one bag); a restarted observer re-initialises from the first
state it receives and re-converges (its estimates are missing meanwhile; the controller
compensates only with estimates younger than ``compensation_timeout``); while the controller
is down the simulator's command watchdog applies zero torque (or holds).

Order and start: every child starts at once (the live view and the recorder first, the
simulator last); the simulator's first state waits for its peers anyway (its start handshake).
With a recorder here (``--record``) or on the other host (``--peer-recorder``), bringup starts
the simulator paused (``start_paused``, unless ``--set`` gives it) and releases it with a call
of its ``~/start`` service (:class:`SimRelease`) once the ROS graph shows the recorder node
subscribed to the controller's and the observer's topics (:data:`RECORDED_BEFORE_START`) and to
every topic the simulator publishes (:mod:`.watch`: what the recorder offers on the graph, not
its log), at most :data:`RECORDER_READY_TIMEOUT` after the children started; the simulator's
first state then waits for the recorder's ``/joint_states`` subscription and ``start_settle``
too, so the bag holds every state from the first. A restarted simulator is released again.
With a ``start_paused`` of the user's (whose own call of ``~/start`` releases the simulator),
bringup starts the simulator's process only once the graph shows the recorder subscribed to
:data:`RECORDED_BEFORE_START`.

``--duration``: in lockstep the simulator's own step count (it ends the run); in real time the
simulated time the states cover, counted from the first state (:meth:`.watch.Watch.covered`:
``--duration 5`` at 250 Hz is at least 1251 states, a few more while the run stops); where
bringup runs no simulator (``--only`` without it: a driver's system, or the simulator on the
other host), wall-clock time from the children's start. A run with a duration whose first
state has not come ``--start-timeout`` after the children started stops with exit status 1,
and so does one that ends without a state (a recorded one: whose bag holds no
``/joint_states``).

Bringup killed (SIGKILL, a crash: nothing of its own can stop the children): every child is
started through :data:`DIE_WITH_PARENT`, which asks the kernel (Linux ``PR_SET_PDEATHSIG``)
for SIGTERM when bringup dies and then executes the node in place (same pid); each node then
stops as after a SIGTERM (the recorder finishes the bag), and none is left running.

Stopping (:func:`stop_all`): SIGINT to the simulator, then the controller and the observer, the
recorder last (given :data:`RECORDER_STOP_TIMEOUT` to finish the file); SIGKILL for
stragglers. :func:`check_bag` then reads the bag's summary (with the states it holds).
SIGINT / SIGTERM to bringup end the run (:func:`supervise` installs the handlers). The status
line (:meth:`.watch.Watch.line`, once a second): sim time, state and estimate rates, RMS
estimation error over the last second, collision.
"""

import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from ..core import params as P
from ..nodes.conversions import in_namespace
from ..errors import ParameterError
from ..nodes.live_node import is_loopback
from .options import BringupOptions
from .params import (check_namespace, child_commands, LIVE, NODES, RECORDER,
                     recorder_topics, released_by_bringup)
from .watch import Watch

STOP_TIMEOUT = 2.5
#: The recorder gets longer to stop: it writes the last chunk, the summary and the footer [s].
RECORDER_STOP_TIMEOUT = 15.0
#: Topics of the controller and the observer the recorder must subscribe to before the
#: simulator is released, besides its own (docs/ROS.md, "Recording and the report"), and
#: how long to wait for that [s].
RECORDED_BEFORE_START = ('/effort_controller/commands', '/fto_observer/external_torque',
                         '/fto_observer/external_joint_torques', '/fto_observer/external_wrench',
                         '/fto_observer/collision')
RECORDER_READY_TIMEOUT = 30.0
#: The simulator's topics the release does not wait for: every node's own (the recorder's
#: first discovery pass takes them with its own node's).
NOT_AWAITED = ('/parameter_events', '/rosout')
#: Topics with one message per sample in lockstep (checked in the bag after the run).
PER_SAMPLE_TOPICS = ('/joint_states', '/almega_sim/true_disturbance', '/clock') + \
    RECORDED_BEFORE_START


#: Run by ``python -c`` before a child's command with bringup's pid and the command: SIGTERM
#: to the child when bringup dies (``prctl(PR_SET_PDEATHSIG)``, kept across ``exec``; where
#: there is no prctl, nothing), exit at once if bringup died already, then exec the command.
#: Every child is started from bringup's main thread (the signal follows the thread that
#: forked, not the process).
DIE_WITH_PARENT = ('import ctypes, os, signal, sys\n'
                   'try:\n'
                   '    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG\n'
                   'except (AttributeError, OSError):\n'
                   '    pass\n'
                   'if os.getppid() != int(sys.argv[1]):\n'
                   '    sys.exit(1)\n'
                   'os.execvp(sys.argv[2], sys.argv[2:])\n')


def dying_with_parent(cmd: List[str]) -> List[str]:
    """Return ``cmd`` started through :data:`DIE_WITH_PARENT` (this process the parent)."""
    return [sys.executable, '-c', DIE_WITH_PARENT, str(os.getpid()), *cmd]


class Child:
    """One child process with its output relayed line by line with a name prefix; it dies
    with this process (:data:`DIE_WITH_PARENT`)."""

    def __init__(self, name: str, cmd: List[str], env: Dict[str, str],
                 on_line: Optional[Callable[[str], None]] = None) -> None:
        self.name, self.cmd, self.env = name, cmd, env
        self.on_line = on_line
        self.proc: Optional[subprocess.Popen] = None
        self.restarts = 0
        self.start()

    def start(self) -> None:
        """Start (or restart) the process."""
        self.proc = subprocess.Popen(dying_with_parent(self.cmd), env=self.env,
                                     stdout=subprocess.PIPE,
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


class SimRelease:
    """Releases a simulator that bringup started paused, once the recorder is ready.

    Polled from the supervision loop (never blocks it): waits until the simulator's
    ``~/start`` service is on the graph, then until the graph shows the recorder subscribed to
    ``topics`` and to every topic the simulator publishes (except :data:`NOT_AWAITED` and
    those the recorder's ``topics`` parameter leaves out), at most ``timeout`` [s] (then a
    warning, and the release anyway); then calls ``~/start``.

    With ``start_sim`` (the simulator is not started yet: a ``start_paused`` of the user's,
    whose own call of ``~/start`` releases it) the wait is for ``topics`` only and its end
    starts the simulator's process instead.

    Args:
        watch: bringup's graph view.
        topics: Fully qualified topics of the other nodes to wait for.
        recorded: The recorder's ``topics`` parameter (fully qualified; None: every topic).
        timeout: How long to wait for the recorder [s].
        start_sim: Starts the simulator's process (None: it runs, paused).
    """

    def __init__(self, watch: Watch, topics: Sequence[str], recorded: Optional[Sequence[str]],
                 timeout: float, start_sim: Optional[Callable[[], None]] = None) -> None:
        self.watch, self.topics, self.timeout = watch, list(topics), timeout
        self.recorded = None if recorded is None else set(recorded)
        self.start_sim = start_sim
        self.again()

    def again(self) -> None:
        """Wait for (and release) the simulator anew: at the start, and after its restart."""
        self.pending, self.ready, self.since = True, False, time.monotonic()

    def poll(self) -> None:
        """Advance the release by what the graph shows now."""
        if not self.pending:
            return
        waited = time.monotonic() - self.since
        if not self.ready:
            sim_topics: Optional[List[str]] = []
            if self.start_sim is None:
                if not self.watch.sim_ready() and waited < self.timeout:
                    return
                sim_topics = self.watch.sim_topics()
                if sim_topics is None and waited < self.timeout:
                    return
            topics = set(self.topics) | {t for t in sim_topics or () if t not in NOT_AWAITED}
            if self.recorded is not None:
                topics &= self.recorded
            missing = self.watch.recorder_missing(topics)
            if missing and waited < self.timeout:
                return
            if missing:
                print(f'[bringup] WARNING: after {waited:.1f} s the graph shows no recorder '
                      f'subscription on {missing}; starting {P.SIM} anyway (the bag may miss '
                      'their first messages)', flush=True)
            else:
                print(f'[bringup] the recorder subscribes to {len(topics)} topics '
                      f'{waited:.2f} s after the start; starting {P.SIM}', flush=True)
            self.ready = True
        if self.start_sim is not None:
            self.start_sim()
            self.pending = False
            return
        answer = self.watch.release_sim()
        if answer is not None:
            self.pending = False
            if not answer:
                print(f'[bringup] WARNING: {P.SIM} refused ~/start', flush=True)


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


def check_bag(path: Path, lockstep: bool = False, published: Optional[int] = None,
              namespace: str = '') -> Tuple[bool, int]:
    """Print what the recorded bag holds; return whether it was finished and its states.

    Reads only the footer and the summary (mcap's seeking reader), so it is quick on any size.
    The line names the states the bag holds (its ``/joint_states`` messages). In lockstep
    every state has one message on each topic of :data:`PER_SAMPLE_TOPICS`: with the
    simulator's ``published`` count, each topic's recorded count is compared with it and the
    line says ``published = recorded`` or names every topic that differs (a warning, which
    does not change the result); without it, with the ``/joint_states`` count.

    Args:
        path: The ``--record`` file.
        lockstep: Whether the run was lockstep (check the per-sample counts).
        published: States the simulator published (its final counts), if known.
        namespace: The system's namespace (``bringup --namespace``).

    Returns:
        Whether the file has a summary with a Statistics record (the recorder closed it), and
        the ``/joint_states`` messages it holds (0 when it is unfinished).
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
        return False, 0
    st = summary.statistics
    counts = {c.topic: st.channel_message_counts.get(cid, 0)
              for cid, c in summary.channels.items()}
    topics = [in_namespace(t, namespace) for t in PER_SAMPLE_TOPICS]
    recorded = counts.get(topics[0], 0)
    print(f'[bringup] recorded {path}: {st.message_count} messages on {st.channel_count} '
          f'topics in {st.chunk_count} chunks, {path.stat().st_size / 1e6:.2f} MB, complete; '
          f'{recorded} states ({topics[0]})', flush=True)
    if lockstep:
        states = recorded if published is None else published
        what = 'states published' if published is not None else 'states recorded'
        short = {t: counts.get(t, 0) for t in topics if counts.get(t, 0) != states}
        if short:
            print(f'[bringup] WARNING: {states} {what} but '
                  + ', '.join(f'{t} ({n})' for t, n in short.items())
                  + ' recorded', flush=True)
        elif published is not None:
            print(f'[bringup] published = recorded: {states} messages on each of the '
                  f'{len(PER_SAMPLE_TOPICS)} per-sample topics', flush=True)
    return True, recorded


def restart_recorder(child: Child, options: BringupOptions, bags: List[Path]) -> Path:
    """Point the recorder's command at a new bag before its restart (the first free
    ``<stem>.restart<k>.mcap`` beside ``--record``; any with ``--overwrite``), through one
    more params file beside its own (a later file wins); append it to ``bags``; return it."""
    import yaml
    first = Path(options.record)
    k = len(bags) + 1
    path = first.with_name(f'{first.stem}.restart{k}{first.suffix}')
    while path.exists() and not options.overwrite:
        k += 1
        path = first.with_name(f'{first.stem}.restart{k}{first.suffix}')
    own = Path(child.cmd[child.cmd.index('--params-file') + 1])
    extra = own.with_name(f'recorder_restart{len(bags) + 1}.yaml')
    node = f'{options.namespace}/{RECORDER[0]}' if options.namespace else RECORDER[0]
    extra.write_text(yaml.safe_dump({node: {'ros__parameters': {'output': str(path)}}}))
    child.cmd = [*child.cmd, '--params-file', str(extra)]
    bags.append(path)
    return path


def supervise(options: BringupOptions, cmds: Dict[str, List[str]], env: Dict[str, str],
              sim_counts: Optional[SimCounts] = None,
              bags: Optional[List[Path]] = None) -> int:
    """Start the children, release the simulator, print the status, stop everything; return
    the exit status (the module docstring says when the run ends and with what status).

    ``sim_counts`` (if given) follows the simulator's output for its final counts; ``bags``
    (if given) gets the bag of each restarted recorder (:func:`restart_recorder`)."""
    bags = [] if bags is None else bags
    stopping = threading.Event()

    def on_signal(signum, frame):
        stopping.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    children = {}
    sim_here = P.SIM in cmds
    released = sim_here and released_by_bringup(options)
    # a start_paused of the user's: the simulator starts once the recorder is ready
    deferred = sim_here and not released and bool(options.record or options.peer_recorder)

    def start(name: str) -> None:
        feed = sim_counts.feed if name == P.SIM and sim_counts is not None else None
        children[name] = Child(name, cmds[name], env, feed)
    for name in (LIVE[0], RECORDER[0], *NODES):  # the live view first: a client sees it all
        if name in cmds and not (deferred and name == P.SIM):
            start(name)
    t0 = time.monotonic()
    watch = Watch(options.namespace, status=not options.no_status)
    release = None
    if released or deferred:
        namespace = options.namespace
        release = SimRelease(watch, [in_namespace(t, namespace) for t in RECORDED_BEFORE_START],
                             recorder_topics(options), RECORDER_READY_TIMEOUT,
                             (lambda: start(P.SIM)) if deferred else None)
    started = ', '.join(f'{c.name} (pid {c.proc.pid})' for c in children.values())
    print(f'[bringup] started {started}; mode {options.mode}; '
          f'domain {env.get("ROS_DOMAIN_ID", "0")}', flush=True)
    counted = options.duration and options.mode == 'realtime'
    code = 0
    last = t0
    first_said = False
    try:
        while not stopping.is_set():
            time.sleep(0.05)
            if stopping.is_set():  # a Ctrl-C reaches the children too: not a death
                break
            now = time.monotonic()
            if release is not None:
                release.poll()
            if not first_said and watch.first_state is not None:
                first_said = True
                print(f'[bringup] first state {watch.first_state - t0:.2f} s after the start',
                      flush=True)
            if counted and (watch.covered() >= options.duration - 1e-9 if sim_here
                            else now - t0 >= options.duration):
                print(f'[bringup] --duration {options.duration:g} s reached', flush=True)
                break
            if (options.duration and sim_here and watch.first_state is None
                    and now - t0 > options.start_timeout):
                print(f'[bringup] ERROR: no state {now - t0:.1f} s after the start '
                      f'(--start-timeout {options.start_timeout:g}); stopping everything',
                      flush=True)
                code = 1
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
                    into = ''
                    if child.name == RECORDER[0] and options.record:
                        before = bags[-1] if bags else options.record
                        into = (f', recording into {restart_recorder(child, options, bags)} '
                                f'({before} ends where it was killed)')
                    child.start()
                    if child.name == P.SIM and released:
                        release.again()
                    print(f'[bringup] {what}; restarted {child.name} (pid {child.pid}) '
                          f'(restart {child.restarts} of at most {options.max_restarts})'
                          f'{into}', flush=True)
                    continue
                if options.restart:
                    what += f' after {child.restarts} restarts (--max-restarts)'
                print(f'[bringup] {what}; stopping everything', flush=True)
                code = 1
                break
            if not options.no_status and now - last >= 1.0:
                print(watch.line(now - last), flush=True)
                last = now
    finally:
        stop_all(children)
        states = watch.states_total
        watch.close()
    published = sim_counts.states_published if sim_counts is not None else None
    if code == 0 and options.duration and sim_here and (
            published if published is not None else states) == 0:
        print(f'[bringup] ERROR: the run asked for --duration {options.duration:g} s and '
              f'{P.SIM} published no state', flush=True)
        code = 1
    return code


def run_system(options: BringupOptions) -> int:
    """Run the system of ``options``: the children, their supervision, the bag check.

    The options are checked before any child starts. Discovery is limited to this machine
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the caller set the variable; with
    ``domain_id`` every child (and this process, for its graph view) gets that
    ``ROS_DOMAIN_ID``.

    Returns:
        The exit status (``bringup``'s): 0 after a stop or a complete lockstep run; 1 when a
        child died (beyond ``max_restarts``), the bag was left unfinished, or a run with a
        duration produced no state (none published, or none in the bag); 2 when a child
        refused its configuration.

    Raises:
        ParameterError: An invalid option (domain id, ``max_restarts``, ``start_timeout``,
            namespace, ``live``, ``record`` with ``peer_recorder``, a parameter's path).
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
    if not options.start_timeout > 0:
        raise ParameterError('--start-timeout', options.start_timeout, 'a time > 0 [s]')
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
        bags: List[Path] = []
        code = supervise(options, child_commands(options, workdir), env, sim_counts, bags)
    if options.record:
        for earlier in [Path(options.record), *bags][:-1]:   # killed recorders' files
            check_bag(earlier, namespace=options.namespace)
        complete, states = check_bag(Path(bags[-1] if bags else options.record),
                                     options.mode == 'lockstep', sim_counts.states_published,
                                     options.namespace)
        if code == 0 and not complete:
            code = 1
        elif code == 0 and options.duration and states == 0:
            print(f'[bringup] ERROR: the run asked for --duration {options.duration:g} s and '
                  f'the bag holds no state: not a recording of the run', flush=True)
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


__all__ = ['Child', 'NOT_AWAITED', 'PER_SAMPLE_TOPICS', 'RECORDED_BEFORE_START',
           'RECORDER_READY_TIMEOUT', 'RECORDER_STOP_TIMEOUT', 'STOP_TIMEOUT', 'SimRelease',
           'SimCounts', 'check_bag', 'describe_exit', 'run_system', 'stop_all', 'supervise']
