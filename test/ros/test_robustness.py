"""Robustness of the ROS system: faults, load, shutdown, isolation, bad configuration.

Each case of docs/ROBUSTNESS.md that is not covered elsewhere is tested here (the table names
the test). Every ROS process runs in its own domain with localhost discovery and is stopped in
a finally (``rostest``). The long soak is ``test/soak.py --minutes 10``; the suite runs the same
code for :data:`SOAK_SECONDS`.
"""

import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from almega_fto_ros.core import params as P
from almega_fto_ros.core.estimation.stream import build_stream
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.params import node_params
from almega_fto_ros.core.scenario import build_model, load_scenario
from almega_fto_ros.nodes.diagnostics import TickMonitor
from almega_fto_ros.recording.reader import BagReader, read_bag

import soak
from rostest import ROOT, Collector, idle_stage, ros_env, start, stop, unique_domain

NS = 1_000_000_000
NAMES = ['joint_1', 'joint_2', 'joint_3']
CONFIG = [ROOT / 'config' / 'almega_fto.yaml',
          ROOT / 'config' / 'scenarios' / 'paper_table1.yaml']
#: Length of the in-suite soak after the first state [s] (ALMEGA_SOAK_SECONDS overrides).
SOAK_SECONDS = float(os.environ.get('ALMEGA_SOAK_SECONDS', '15'))
#: Stop deadline of every node after SIGINT/SIGTERM to bringup [s].
STOP_DEADLINE = 3.0
#: The simulator's line once the controller answered its first state (real time: stepping).
FIRST_COMMAND = r'first command, [\d.]+ s after the first state: stepping'
#: The restart run's settings: the paper scenario plus a constant 20 N·m bias on every joint
#: (on the 1 N·m sine alone, 2 % is the observer's own lag error K1/K2·dτ_d/dt = 0.02 N·m),
#: and the controller's damping lowered for 250 Hz (at 4 ms the packaged kd makes axis 3's
#: command ring at its 200 N·m limit from t ≈ 4.2 s); the collision levels are raised above the
#: bias (it is a known load here, not a collision).
RESTART_SETS = ['effort_controller.kd=[1000.0, 1000.0, 400.0]',
                'almega_sim.disturbances=[paper_sin, bias]',
                'almega_sim.disturbance.bias.type=constant',
                'almega_sim.disturbance.bias.value=20.0',
                'fto_observer.collision.contact_threshold=40.0',
                'fto_observer.collision.collision_threshold=50.0']
#: Re-convergence: within this fraction of |τ_d| on every joint ...
CONVERGED_FRACTION = 0.02
#: ... from this long after the first state the (re)started observer received [s].
CONVERGENCE_TIME = 0.1


# -- helpers ----------------------------------------------------------------------------------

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


# -- deadline accounting (no ROS) -------------------------------------------------------------

def test_tick_monitor_counts_ticks_late_by_more_than_one_period():
    """A tick is an overrun when it starts more than one period after its nominal time; one
    stall counts once (the schedule re-anchors), jitter below a period never counts."""
    now = [0.0]
    mon = TickMonitor(0.004, clock=lambda: now[0])
    starts = [0.0, 0.004, 0.0085, 0.012, 0.0165,  # jitter < one period
              0.030,                               # 10 ms after the nominal 20 ms: overrun
              0.034, 0.038]                        # on the new schedule
    flags = []
    for t in starts:
        now[0] = t
        flags.append(mon.tick())
    assert flags == [False] * 5 + [True, False, False]
    assert mon.ticks == 8 and mon.overruns == 1 and mon.missed_periods == 2
    assert mon.overrun_rate == pytest.approx(1 / 7)
    assert mon.max_lateness == pytest.approx(0.010)
    assert mon.wall_rate() == pytest.approx(7 / 0.038)


# -- bad configuration: clear message, exit status 2 ------------------------------------------

def test_bad_files_and_robot_descriptions_exit_2_with_a_clear_message(tmp_path):
    """A missing ``urdf_path``, a URDF that does not parse, configured joints the URDF lacks,
    a recorder output in a missing directory, a params file rcl cannot parse: the node exits 2
    with one line naming the problem (no traceback). bringup
    refuses a missing ``urdf_path``, an existing ``--record`` file without ``--overwrite`` and a
    ``--record`` path under a regular file before starting anything (exit 2), and exits 2 when
    its children refuse their robot description (no restart, even with ``--restart``)."""
    env = ros_env(unique_domain())
    existing = tmp_path / 'exists.mcap'
    existing.write_bytes(b'precious')
    a_file = tmp_path / 'plain_file'
    a_file.write_text('')
    broken = '<robot name="broken"><link name="base_link">'
    aliased = tmp_path / 'aliased.yaml'  # valid YAML that rcl's parser refuses
    aliased.write_text('fto_observer:\n  ros__parameters:\n    K1: &gain [1.0, 2.0, 3.0]\n'
                       '    K2: *gain\n')
    cases = {
        'sim urdf_path missing': (node_cmd('sim_node', params_file(
            tmp_path, 'almega_sim', urdf_path='/nonexistent/arm.urdf',
            joint_names=NAMES)), ['cannot read URDF file /nonexistent/arm.urdf',
                                  'No such file']),
        'observer URDF does not parse': (node_cmd('observer_node', params_file(
            tmp_path, 'fto_observer', robot_description=broken,
            joint_names=NAMES)), ['cannot parse URDF from robot_description']),
        'controller lacks joints': (node_cmd('controller_node', params_file(
            tmp_path, 'effort_controller', joint_names=['joint_1', 'joint_2', 'joint_9'])),
            ["no movable joint(s) ['joint_9']"]),
        'recorder output directory missing': (
            ['-m', 'almega_fto_ros.nodes.recorder_node', '--ros-args', '-p',
             f'output:={tmp_path}/no/such/dir/run.mcap'],
            ['mcap_recorder.output', 'No such file or directory']),
        'bringup urdf_path missing': (bringup_cmd(
            '--set', '/**.urdf_path=/nonexistent/arm.urdf', '--set',
            f'/**.joint_names={NAMES}'), ["'almega_sim.urdf_path' = '/nonexistent/arm.urdf'",
                                          'no such file']),
        'bringup record exists': (bringup_cmd('--record', str(existing)),
                                  ['--record', 'overwrite']),
        'bringup record under a file': (bringup_cmd('--record', str(a_file / 'run.mcap')),
                                        ['--record', 'plain_file is not a directory']),
        'bringup children refuse the URDF': (bringup_cmd(
            '--restart', '--no-status', '--set', f'/**.robot_description={broken}',
            '--set', f'/**.joint_names={NAMES}'),
            ['refused its configuration', 'cannot parse URDF']),
        'params file rcl refuses': (node_cmd('observer_node', aliased),
                                    ['[ERROR] cannot initialise ROS', 'aliasing']),
    }
    procs = {}
    try:
        for i, (name, (cmd, _)) in enumerate(cases.items()):
            procs[name] = start(cmd, env, tmp_path / f'case{i}.log')
        codes = {name: proc.wait(240) for name, proc in procs.items()}  # 9 starts at once
    finally:
        for proc in procs.values():
            stop(proc)
    for i, (name, (_, expected)) in enumerate(cases.items()):
        log = read(tmp_path / f'case{i}.log')
        assert codes[name] == 2, (name, log[-2000:])
        for text in expected:
            assert text in log, (name, text, log[-2000:])
        assert 'Traceback' not in log, (name, log[-2000:])
    assert existing.read_bytes() == b'precious'
    for i, name in enumerate(cases):
        if name.startswith('bringup') and 'children' not in name:
            assert 'started' not in read(tmp_path / f'case{i}.log'), name


def test_restarts_are_bounded_by_max_restarts(capsys):
    """A child that keeps dying is restarted at most ``--max-restarts`` times; then bringup
    names it, stops the others and returns 1 (supervise() with stand-in children)."""
    from almega_fto_ros.cli import bringup
    from almega_fto_ros.system.params import NODES
    from almega_fto_ros.system.supervisor import supervise
    args = bringup.options(bringup.parse_args(['--restart', '--max-restarts', '2',
                                               '--no-status']))
    sleeper = [sys.executable, '-c', 'import time; time.sleep(30)']
    cmds = {name: sleeper for name in NODES}
    cmds['effort_controller'] = [sys.executable, '-c', 'raise SystemExit(3)']
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = supervise(args, cmds, dict(os.environ))
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    out = capsys.readouterr().out
    assert code == 1, out
    assert 'exited with status 3 after 2 restarts (--max-restarts); stopping everything' in out
    assert 'restart 2 of at most 2' in out


def test_domain_id_reaches_every_child(monkeypatch, tmp_path):
    """``--domain-id N`` puts ``ROS_DOMAIN_ID=N`` into the children's environment (and this
    process's, for the status monitor); out of range it is refused naming the option."""
    from almega_fto_ros.cli import bringup
    from almega_fto_ros.errors import ParameterError
    from almega_fto_ros.system import supervisor
    seen = {}

    def fake_supervise(args, cmds, env, sim_counts=None):
        seen['env'] = env
        return 0

    monkeypatch.setattr(supervisor, 'supervise', fake_supervise)
    monkeypatch.setenv('ROS_DOMAIN_ID', '7')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    assert bringup.run(bringup.parse_args(['--domain-id', '42', '--no-status'])) == 0
    assert seen['env']['ROS_DOMAIN_ID'] == '42' and os.environ['ROS_DOMAIN_ID'] == '42'
    with pytest.raises(ParameterError, match='--domain-id'):
        bringup.run(bringup.parse_args(['--domain-id', '300']))
    with pytest.raises(ParameterError, match='--max-restarts'):
        bringup.run(bringup.parse_args(['--max-restarts', '-1']))


# -- faults: a child killed with SIGKILL ------------------------------------------------------

def test_killed_child_is_named_with_its_signal_and_bringup_exits_1(tmp_path):
    """kill -9 of each node in turn (one bringup per node, run side by side) during a real-time
    run: bringup names the child, its pid and the signal, stops the others and exits 1."""
    runs = {}
    try:
        for name in ('almega_sim', 'effort_controller', 'fto_observer'):
            log = tmp_path / f'{name}.log'
            runs[name] = (start(bringup_cmd('--no-status', '--rate', '100'),
                                ros_env(unique_domain()), log), log)
        pids = {}
        for name, (proc, log) in runs.items():
            assert wait_log(log, r'first state published', 60, proc), read(log)[-2000:]
            pids[name] = soak.child_pids(read(log))
        for name, (proc, log) in runs.items():  # the loop is closed: the arm steps
            assert wait_log(log, FIRST_COMMAND, 60, proc), read(log)[-2000:]
        for name in runs:
            os.kill(pids[name][name], signal.SIGKILL)
        codes = {name: proc.wait(30) for name, (proc, _) in runs.items()}
    finally:
        for proc, _ in runs.values():
            stop(proc)
    for name, (_, log) in runs.items():
        text = read(log)
        assert codes[name] == 1, text[-2000:]
        pid = pids[name][name]
        assert (f'[bringup] {name} (pid {pid}) killed by signal SIGKILL (9); stopping '
                'everything') in text, text[-2000:]
        assert set(pids[name]) == {'almega_sim', 'effort_controller', 'fto_observer'}, pids
        assert all(not alive(p) for p in pids[name].values()), pids[name]


# -- faults: restarts ---------------------------------------------------------------------------

def _restart(log: Path, proc, name: str, pids: Dict[str, int]) -> int:
    """kill -9 ``name``; wait for bringup to restart it; return the new pid."""
    os.kill(pids[name], signal.SIGKILL)
    found = wait_log(log, rf'\[bringup\] {name} \(pid {pids[name]}\) killed by signal SIGKILL '
                     rf'\(9\); restarted {name} \(pid (\d+)\)', 30, proc)
    assert found, read(log)[-3000:]
    return int(found[0].group(1))


@pytest.fixture(scope='module')
def restart_run(tmp_path_factory):
    """One real-time bringup run with ``--restart --record``: the observer, the controller and
    the simulator are killed with SIGKILL in turn, each after the system ran steadily; then
    SIGINT. Returns the log, the pids, the exit status, the kill times and the bag path."""
    tmp = tmp_path_factory.mktemp('restart')
    log, bag = tmp / 'bringup.log', tmp / 'restart.mcap'
    args = ['--restart', '--no-status', '--record', str(bag)]
    for text in RESTART_SETS:
        args += ['--set', text]
    domain = unique_domain()
    col = Collector(domain, {'/fto_observer/external_joint_torques': JointState})
    proc = start(bringup_cmd(*args), ros_env(domain), log)
    events = {}

    def estimates(n: int, timeout: float = 60.0) -> None:
        """Wait until ``n`` more estimates arrived (simulated time, whatever the load)."""
        topic = '/fto_observer/external_joint_torques'
        with col.lock:
            target = len(col.msgs[topic]) + n
        assert col.wait_for(topic, target, timeout), read(log)[-3000:]

    def then(pattern: str, action, timeout: float = 60.0):
        """Do ``action()``, then wait for one more line matching ``pattern`` than before."""
        n = len(re.findall(pattern, read(log)))
        result = action()
        assert wait_log(log, pattern, timeout, proc, count=n + 1), read(log)[-3000:]
        return result

    try:
        assert wait_log(log, r'first state published', 90, proc), read(log)[-3000:]
        pids = soak.child_pids(read(log))
        old = dict(pids)
        estimates(250)  # 1 s of simulated time (250 Hz) before each fault and after the last
        pids['fto_observer'] = then(r'\[fto_observer\].*observer initialised from',
                                    lambda: _restart(log, proc, 'fto_observer', pids))
        estimates(300)  # the convergence window: 1.2 s of estimates before the next fault
        events['controller_killed'] = time.time_ns()
        pids['effort_controller'] = then(r'command watchdog cleared',
                                         lambda: _restart(log, proc, 'effort_controller', pids))
        estimates(250)
        events['sim_killed'] = time.time_ns()
        pids['almega_sim'] = then(r'first command, [\d.]+ s after the first state',
                                  lambda: _restart(log, proc, 'almega_sim', pids))
        estimates(300)
        os.kill(proc.pid, signal.SIGINT)
        proc.wait(30)
    finally:
        code = stop(proc)
        col.close()
    return {'log': read(log), 'code': code, 'pids': pids, 'old': old, 'events': events,
            'bag': bag}


def _bag_sessions(bag: Path):
    """Read the restart bag: per topic, the messages of session 1 (before the simulator
    restart) and session 2, split at the log time of the first state of the new simulator."""
    msgs = sorted(read_bag(bag, ['/joint_states', '/almega_sim/true_disturbance',
                                 '/fto_observer/external_joint_torques', '/diagnostics',
                                 '/effort_controller/commands']),
                  key=lambda m: m.log_time_ns)
    split = None
    last = -1
    for m in msgs:
        if m.topic == '/joint_states':
            ns = stamp_ns(m.msg)
            if ns < last:
                split = m.log_time_ns
                break
            last = ns
    assert split is not None, 'the stamps never went back'
    sessions = ({}, {})
    for m in msgs:
        sessions[m.log_time_ns >= split].setdefault(m.topic, []).append(m)
    return sessions


def _initialised_at(log: str) -> List[int]:
    """Return the stamps [ns] the observer says it (re)initialised from, in order."""
    return [int(round(float(t) * 250)) * NS // 250 for t in
            re.findall(r'\[fto_observer\].*observer initialised from the state at t = (\S+) s',
                       log)]


def _errors(estimates: Dict[int, np.ndarray], truth: Dict[int, np.ndarray], start_ns: int,
            begin: float, end: float) -> np.ndarray:
    """Return max_j |tau_hat_j - tau_d,j| / |tau_d,j| of the estimates stamped from ``begin``
    to ``end`` seconds after ``start_ns``, in stamp order."""
    return np.array([float(np.max(np.abs(estimates[k] - truth[k]) / np.abs(truth[k])))
                     for k in sorted(estimates)
                     if start_ns + begin * NS <= k <= start_ns + end * NS and k in truth])


def test_restarts_are_reported_with_the_new_pid_and_a_clean_stop(restart_run):
    """With --restart each SIGKILLed node is named (pid, signal) and restarted under a new pid;
    SIGINT then stops everything with exit status 0; no process survives."""
    run = restart_run
    assert run['code'] == 0, run['log'][-3000:]
    for name in ('fto_observer', 'effort_controller', 'almega_sim'):
        assert run['pids'][name] != run['old'][name]
        assert f'restarted {name} (pid {run["pids"][name]}) (restart 1 of at most' in run['log']
    for pid in list(run['pids'].values()) + list(run['old'].values()):
        assert not alive(pid), pid
    assert BagReader(run['bag']).scan().complete


def _replay_session(session: dict, start_ns: int,
                    node: Dict[int, np.ndarray]) -> Tuple[Dict[int, np.ndarray], int]:
    """Push the session's recorded states from ``start_ns`` on through a fresh observer of the
    restart run's parameters: what the restarted fto_observer computed from the states it got.
    A state in the span of the node's recorded estimates without an estimate of its own is one
    the node did not receive (a restarted node can miss a state while its match completes; it
    bridges the gap): the replay leaves it out too. Stops at the first gap of the recording.
    Returns (estimates by stamp, the states left out)."""
    sets = dict(text.split('=', 1) for text in RESTART_SETS if text.startswith('fto_observer'))
    overrides = {'/**': {'rate_hz': 250.0},
                 'fto_observer': {k.split('.', 1)[1]: float(v) for k, v in sets.items()}}
    values = load_scenario('paper_table1', overrides=overrides).values[P.OBSERVER]
    stream = build_stream(values, build_model(values))
    span = (min(node), max(node)) if node else (0, -1)
    out, last, left_out = {}, None, 0
    for m in sorted(session['/joint_states'], key=lambda m: stamp_ns(m.msg)):
        ns = stamp_ns(m.msg)
        if ns < start_ns:
            continue
        if last is not None and ns - last > 1.5 * NS / 250:
            break
        last = ns
        if span[0] <= ns <= span[1] and ns not in node:
            left_out += 1
            continue
        result = stream.push(ns, np.array(m.msg.position), np.array(m.msg.velocity),
                             np.array(m.msg.effort))
        if result.tau_hat is not None:  # None: a repeated stamp (the initial state published
            out[ns] = result.tau_hat    # again while no command came), rejected as by the node
    return out, left_out


def _states_missed(session: dict) -> int:
    """Return the observer's ``states_missed`` in its session's last diagnostics status."""
    values = [values_of(s) for m in session['/diagnostics'] for s in m.msg.status
              if s.name == '/fto_observer']
    return int(values[-1]['states_missed'])


def test_restarted_observer_reconverges_within_100_ms(restart_run):
    """After the observer's restart, and after the simulator's restart (stamps go back: the
    observer resets), the node computes exactly what a fresh observer computes from the state
    it says it initialised from (an offline replay of the recorded states, to 1e-9 N·m, on
    every estimate the bag holds: the recorder sees a restarted node's first estimates only
    once discovery matched its new publishers, up to ~1.5 s later under load), and that
    estimate re-converges: within 2 % of the true disturbance (matched by stamp) on every
    joint in the median of the samples from 100 ms to 200 ms after that state, within 5 % at
    each of them, median below 0.5 % up to 1 s. (Single samples may exceed 2 % when the loop
    itself is shaken: on a loaded machine a stall of the controller makes the arm move faster
    than the sampled observer follows, see docs/ROBUSTNESS.md.)"""
    run = restart_run
    first, second = _bag_sessions(run['bag'])
    starts = _initialised_at(run['log'])
    assert len(starts) == 3 and starts[2] == 0, starts  # start, observer restart, sim restart
    missed_before = 0  # the restarted process counts from zero; session 2 adds to it
    for session, start_ns in ((first, starts[1]), (second, 0)):
        truth = {stamp_ns(m.msg): np.array(m.msg.effort)
                 for m in session['/almega_sim/true_disturbance']}
        node = {stamp_ns(m.msg): np.array(m.msg.effort)
                for m in session['/fto_observer/external_joint_torques']
                if start_ns <= stamp_ns(m.msg)}
        replayed, left_out = _replay_session(session, start_ns, node)
        missed = _states_missed(session)
        # The replay saw what the node saw when the node's own count of missed states says
        # so; a state missed before the recorder matched the node's new publishers (up to
        # ~1.5 s under load) cannot be located: then only the span after the difference it
        # made has decayed (0.5 s: double pole at -100 rad/s) is compared exactly.
        exact_from = start_ns if missed - missed_before == left_out else start_ns + NS // 2
        missed_before = missed
        errors = _errors(replayed, truth, start_ns, CONVERGENCE_TIME, 1.0)
        assert len(errors) >= 250 * 0.9 * 0.9, (start_ns, len(errors))
        early = errors[:int(250 * 0.1) + 1]  # 100 ms to 200 ms after the first state
        assert np.median(early) <= CONVERGED_FRACTION, (start_ns / NS, early)
        assert early.max() <= 2.5 * CONVERGED_FRACTION, (start_ns / NS, early)
        assert np.median(errors) < 0.005, (start_ns / NS, np.median(errors))
        common = sorted(k for k in set(replayed) & set(node) if k >= exact_from)
        assert len(common) >= 50, (start_ns, len(common), len(node))
        worst = max(float(np.abs(node[k] - replayed[k]).max()) for k in common)
        assert worst <= 1e-9, (start_ns, worst)
    observer = [values_of(s) for m in second['/diagnostics'] for s in m.msg.status
                if s.name == '/fto_observer']
    assert observer and int(observer[-1]['restarts_detected']) == 1, observer[-1:]


def test_controller_kill_trips_the_watchdog_and_the_restart_clears_it(restart_run):
    """While the controller is down the simulator's watchdog applies zero torque (states with
    effort exactly 0, from 25 periods after the last command on; how many depends on how soon
    the machine's load lets the restarted controller answer), reports WARN with
    ``watchdog_trips`` in diagnostics (also for a trip shorter than the 1 s report period),
    and clears when the restarted controller commands again."""
    first, _ = _bag_sessions(restart_run['bag'])
    killed = restart_run['events']['controller_killed']
    sim_killed = restart_run['events']['sim_killed']
    zero = sorted(stamp_ns(m.msg) for m in first['/joint_states']
                  if m.log_time_ns > killed and not any(m.msg.effort))
    assert zero, 'no state with zero torque after the controller was killed'
    # before it, the last command was held for the watchdog's 25 periods (0.1 s at 250 Hz)
    states = sorted(first['/joint_states'], key=lambda m: stamp_ns(m.msg))
    before = [tuple(m.msg.effort) for m in states if stamp_ns(m.msg) < zero[0]]
    held = next(i for i, e in enumerate(reversed(before)) if e != before[-1])
    assert held >= 25, held
    sim = [(m.log_time_ns, s) for m in first['/diagnostics'] for s in m.msg.status
           if s.name == '/almega_sim' and m.log_time_ns < sim_killed]
    trips_before = int(values_of([s for t, s in sim if t < killed][-1])['watchdog_trips'])
    warned = [s for t, s in sim if t > killed and level_of(s) == 1
              and s.message.startswith('command watchdog')]
    assert warned and int(values_of(warned[0])['watchdog_trips']) == trips_before + 1, warned
    last = sim[-1][1]  # the restarted controller commands: the watchdog cleared
    assert values_of(last)['watchdog_active'] == 'False', last
    assert 'command watchdog: no command for 0.1 s, applying zero' in restart_run['log']


def test_after_a_simulator_restart_controller_and_recorder_carry_on(restart_run):
    """A restarted simulator starts again from the initial state at t = 0. The controller
    resets (``restarts_detected``) and answers the new states; the recorder keeps recording
    into the same bag: every state of the new session is in it."""
    log = restart_run['log']
    _, second = _bag_sessions(restart_run['bag'])
    states = second['/joint_states']
    assert stamp_ns(states[0].msg) == 0
    np.testing.assert_allclose(states[0].msg.position, [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(states[0].msg.velocity, [1.0, 1.0, 1.0], atol=1e-12)
    counts = soak.parse_counts(log)  # the final counts of the second simulator
    assert int(counts['states_published']) == len(states), (counts, len(states))
    # the controller answered every state of the new session (the recorder saw each command)
    assert len(second['/effort_controller/commands']) >= len(states) - 2
    controller = [values_of(s) for m in second['/diagnostics'] for s in m.msg.status
                  if s.name == '/effort_controller']
    assert controller and int(controller[-1]['restarts_detected']) == 1
    assert 'state stamp went back' in log


# -- the simulator's inputs: watchdog, two commanders, saturation -----------------------------

def test_sim_watchdog_two_command_publishers_and_saturation(tmp_path):
    """almega_sim alone, commanded by the test: two publishers on the command topic give WARN
    with their count; a command beyond the effort limit is clipped to it and counted in
    ``saturated_steps``; no command for ``watchdog_timeout`` trips the watchdog (WARN,
    ``watchdog_trips``, zero torque), and commands again clear it."""
    domain = unique_domain()
    col = Collector(domain, {'/diagnostics': DiagnosticArray, '/joint_states': JointState})
    pub_a = col.node.create_publisher(Float64MultiArray, '/effort_controller/commands', 100)
    pub_b = col.node.create_publisher(Float64MultiArray, '/effort_controller/commands', 100)
    params = params_file(tmp_path, 'almega_sim', wait_subscribers=1, rate_hz=100.0,
                         start_settle=0.2)
    proc = start(node_cmd('sim_node', params), ros_env(domain), tmp_path / 'sim.log')
    limit = RobotModel.from_name('almega16_3axis').effort_limit
    try:
        wait_matched(lambda: pub_a.get_subscription_count() >= 1, 30, read(tmp_path / 'sim.log'))
        good, over = [0.0, 300.0, 50.0], [0.0, 5000.0, -900.0]
        end = time.monotonic() + 15
        status = None
        while time.monotonic() < end:
            pub_a.publish(Float64MultiArray(data=good))
            pub_b.publish(Float64MultiArray(data=over))
            time.sleep(0.02)
            status = diag_status(col, '/almega_sim')
            if (status is not None and int(values_of(status)['saturated_steps']) > 0
                    and values_of(status)['command_publishers'] == '2'):
                break
        assert level_of(status) == 1, (status, read(tmp_path / 'sim.log')[-2000:])
        assert status.message == '2 publishers on /effort_controller/commands'
        with col.lock:
            efforts = [list(m.effort) for m in col.msgs['/joint_states']]
        assert [0.0, limit[1], -limit[2]] in efforts, efforts[-5:]
        # no command: the watchdog trips after 0.1 s and applies zero torque
        status = wait_status(col, '/almega_sim',
                             lambda s: s.message == 'command watchdog active')
        assert level_of(status) == 1 and values_of(status)['watchdog_trips'] == '1', status
        with col.lock:
            n = len(col.msgs['/joint_states'])
        assert col.wait_for('/joint_states', n + 20, 30), read(tmp_path / 'sim.log')[-2000:]
        with col.lock:
            tripped = [list(m.effort) for m in col.msgs['/joint_states'][n:]]
        assert len(tripped) >= 20 and all(e == [0.0, 0.0, 0.0] for e in tripped), tripped[:5]
        col.node.destroy_publisher(pub_b)
        end = time.monotonic() + 10
        while time.monotonic() < end:
            pub_a.publish(Float64MultiArray(data=good))
            time.sleep(0.02)
            status = diag_status(col, '/almega_sim')
            if values_of(status).get('watchdog_active') == 'False' and \
                    values_of(status).get('command_publishers') == '1':
                break
        assert level_of(status) == 0 and status.message == 'running', status
        assert values_of(status)['watchdog_trips'] == '1'
        assert proc.poll() is None
    finally:
        stop(proc)
        col.close()
    assert 'command watchdog cleared' in read(tmp_path / 'sim.log')


# -- the observer's input: timeout, gaps, burst -----------------------------------------------

class ObserverFeed:
    """A running fto_observer (1 kHz stream) fed by the test; consistent states at rest."""

    def __init__(self, tmp: Path) -> None:
        self.domain = unique_domain()
        self.col = Collector(self.domain, {'/diagnostics': DiagnosticArray,
                                           '/fto_observer/external_joint_torques': JointState})
        self.pub = self.col.node.create_publisher(JointState, '/joint_states', 100)
        self.log = tmp / 'observer.log'
        self.proc = start(node_cmd('observer_node', params_file(tmp, 'fto_observer')),
                          ros_env(self.domain), self.log)
        q = np.array([0.1, 0.2, 0.3])
        self.q, self.effort = q.tolist(), RobotModel.from_name('almega16_3axis').gravity(q)
        self.msg = JointState(name=NAMES, position=self.q, velocity=[0.0] * 3,
                              effort=self.effort.tolist())
        self.k = 0

    def wait_ready(self) -> None:
        """Wait until both directions are matched and a state sent gets its estimate."""
        sub = self.col.subs['/fto_observer/external_joint_torques']
        wait_matched(lambda: self.pub.get_subscription_count() >= 1
                     and sub.get_publisher_count() >= 1, 30, read(self.log))
        # a probe state until its estimate comes back: the observer's reader has matched
        # ours too (discovery is not symmetric in time); the tests start streams far later
        end = time.monotonic() + 30
        while self.last() < 0:
            assert time.monotonic() < end, read(self.log)[-2000:]
            self.send(self.k + 1)
            probe_end = time.monotonic() + 0.5
            while self.last() < 0 and time.monotonic() < probe_end:
                time.sleep(0.02)

    def send(self, k: int) -> None:
        """Publish the state at sample k (stamp k ms)."""
        self.msg.header.stamp.sec, self.msg.header.stamp.nanosec = divmod(k * 1_000_000, NS)
        self.pub.publish(self.msg)
        self.k = k

    def last(self) -> int:
        """Return the stamp [ns] of the newest estimate (-1 before the first)."""
        stamps = self.estimates()
        return stamps[-1] if stamps else -1

    def estimates(self) -> List[int]:
        """Return the stamps [ns] of the estimates received so far."""
        with self.col.lock:
            return [stamp_ns(m) for m in self.col.msgs['/fto_observer/external_joint_torques']]

    def diag_status_after(self, t_ns: int):
        """Return the observer's first diagnostics status stamped after ``t_ns`` (wall clock
        [ns]), or None."""
        with self.col.lock:
            msgs = [m for m in self.col.msgs['/diagnostics'] if stamp_ns(m) > t_ns]
        for msg in msgs:
            for status in msg.status:
                if status.name == '/fto_observer':
                    return status
        return None

    def diag_after(self, t_ns: int, timeout: float = 10.0):
        """Wait for the observer's first diagnostics status stamped after ``t_ns`` (wall clock
        [ns]); fail on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            status = self.diag_status_after(t_ns)
            if status is not None:
                return status
            time.sleep(0.05)
        raise AssertionError(f'no diagnostics after {t_ns}: {read(self.log)[-2000:]}')

    def close(self) -> None:
        """Stop the observer and the test node."""
        try:
            stop(self.proc)
        finally:
            self.col.close()


@pytest.fixture(scope='module')
def feed(tmp_path_factory):
    """One fto_observer process shared by the input tests (each starts a new stream)."""
    f = ObserverFeed(tmp_path_factory.mktemp('observer'))
    try:
        f.wait_ready()
        yield f
    finally:
        f.close()


def _start_stream(feed: ObserverFeed) -> Dict[str, int]:
    """Start a new stream far after the previous one; return the counters once its first
    states were used (from a diagnostics status published after that). The jump is decided
    by the state after it (the stream goes on from it: a long gap, not an outlier stamp), so
    two states start the stream."""
    feed.send(feed.k + 100_000)
    feed.send(feed.k + 1)
    wait_matched(lambda: feed.last() == feed.k * 1_000_000, 10, 'first state')
    return counters(feed.diag_after(time.time_ns()))


def counters(status) -> Dict[str, int]:
    """Return the observer's stream counters from a diagnostics status."""
    v = values_of(status)
    return {k: int(v[k]) for k in ('updates', 'gaps', 'states_missed', 'gap_resets', 'resets')}


def test_observer_input_timeout_gap_bridging_and_long_gap_reset(feed):
    """States with a 2-period gap (bridged: counted, no reset), a pause longer than
    ``input_timeout`` (diagnostics STALE, no estimate meanwhile), then states again after a gap
    of 500 periods (counted, reset, estimating again: not STALE)."""
    c0 = _start_stream(feed)
    base = feed.k
    ks = list(range(base + 1, base + 100)) + list(range(base + 102, base + 150))
    for i in range(0, len(ks), 10):  # batches far below the queues' depth, each waited for
        for k in ks[i:i + 10]:
            feed.send(k)
        wait_matched(lambda k=k: feed.last() == k * 1_000_000, 30, f'estimate of state {k}')
    status = feed.diag_after(time.time_ns() + 600_000_000, timeout=5.0)
    assert level_of(status) == 3 and status.message == 'no fresh state', status
    c1 = counters(status)
    assert c1['updates'] - c0['updates'] == 99 + 48
    assert (c1['gaps'] - c0['gaps'], c1['states_missed'] - c0['states_missed']) == (1, 2)
    assert c1['gap_resets'] == c0['gap_resets'] and c1['resets'] == c0['resets']
    n_stale = len(feed.estimates())
    time.sleep(1.0)
    assert len(feed.estimates()) == n_stale  # no estimate without fresh data
    assert feed.estimates()[-1] == (base + 149) * 1_000_000
    resume = base + 149 + 500
    t_resume = time.time_ns()
    status, k = None, resume
    end = time.monotonic() + 5.0
    while status is None and time.monotonic() < end:  # a stream at ~100 Hz until a status
        feed.send(k)
        k += 1
        time.sleep(0.01)
        status = feed.diag_status_after(t_resume)
    c2 = counters(status)
    assert level_of(status) == 0 and status.message == 'estimating', status
    assert c2['updates'] > c1['updates'] and c2['gaps'] - c1['gaps'] == 1
    assert c2['states_missed'] - c1['states_missed'] == 499
    assert c2['gap_resets'] - c1['gap_resets'] == 1
    wait_matched(lambda: feed.last() == feed.k * 1_000_000, 5, 'last state')
    assert 'gap of 0.5 s (499 states missing) in the state stream, more than max_gap = ' \
        '0.05 s' in read(feed.log)
    assert feed.proc.poll() is None


def test_observer_burst_is_bounded_and_every_state_accounted_for(feed):
    """5000 states published as fast as the test can, then a sentinel state: the observer
    keeps up or drops, never queues without bound: the sentinel's estimate comes back (every
    state before it was used or dropped by then), its memory stays flat, and ``updates`` +
    ``states_missed`` account for every state sent (what the DDS queues dropped shows up as
    gaps). How long the burst takes to drain is printed, not bounded (a busy machine)."""
    c0 = _start_stream(feed)
    first = feed.k
    rss0 = soak.rss_kb(feed.proc.pid)
    t0 = time.monotonic()
    for k in range(first + 1, first + 5001):
        feed.send(k)
    burst = time.monotonic() - t0
    sentinel = first + 5001
    feed.send(sentinel)
    wait_matched(lambda: feed.last() == sentinel * 1_000_000, 60, 'sentinel')
    drained = time.monotonic() - t0
    rss1 = soak.rss_kb(feed.proc.pid)
    c1 = counters(feed.diag_after(time.time_ns()))
    updates, missed = c1['updates'] - c0['updates'], c1['states_missed'] - c0['states_missed']
    print(f'burst of 5000 states in {burst:.2f} s: {updates} updates, {missed} missed in '
          f'{c1["gaps"] - c0["gaps"]} gaps, sentinel back {drained:.2f} s after the first, '
          f'VmRSS {rss0} -> {rss1} kB')
    assert updates + missed == sentinel - first, (updates, missed)
    assert updates > 0 and feed.estimates()[-1] == sentinel * 1_000_000
    assert rss1 - rss0 < 20 * 1024, (rss0, rss1)
    assert feed.proc.poll() is None


# -- shutdown, soak, isolation -----------------------------------------------------------------

@pytest.fixture(scope='module')
def soak_run(tmp_path_factory):
    """The short soak: bringup in real time at 250 Hz with --record and the status line, for
    SOAK_SECONDS, stopped with SIGINT to bringup's pid. bringup's environment has no
    ROS_AUTOMATIC_DISCOVERY_RANGE (bringup must default it to LOCALHOST); the children's
    environment and command lines are read from /proc while they run."""
    env = ros_env(unique_domain())
    del env['ROS_AUTOMATIC_DISCOVERY_RANGE']
    seen: Dict[str, dict] = {}

    def inspect(result, proc):
        for name, pid in result.pids.items():
            with open(f'/proc/{pid}/environ', 'rb') as f:
                environ = dict(e.split(b'=', 1) for e in f.read().split(b'\0') if b'=' in e)
            with open(f'/proc/{pid}/cmdline', 'rb') as f:
                cmdline = f.read().split(b'\0')[:-1]
            with open(f'/proc/{pid}/status') as f:
                ppid = int(next(ln for ln in f if ln.startswith('PPid:')).split()[1])
            seen[name] = {'range': environ.get(b'ROS_AUTOMATIC_DISCOVERY_RANGE'),
                          'cmdline': [c.decode() for c in cmdline], 'ppid': ppid}

    result = soak.run_soak(SOAK_SECONDS, tmp_path_factory.mktemp('soak'), env=env,
                           stop_signal=signal.SIGINT, on_started=inspect)
    print(soak.report(result))
    return result, seen


@pytest.mark.deadline('the real-time rate at 250 Hz with recording (README, Robustness)')
def test_soak_memory_is_flat_nothing_is_lost_and_overruns_are_rare(soak_run):
    """At 250 Hz with recording: every process's VmRSS grows less than 5 MB after a 5 s
    warm-up; the bag holds every state the simulator published (its final counts). The
    real-time figures depend on the machine's other load (measured over the run): with less
    than 0.3 core taken by other processes, at least 80 % of the rate and fewer than 10 % of
    the ticks more than one period late; with more (CI's load mode keeps one core busy), 40 %
    and 50 % (the system keeps running, nothing is lost, memory stays flat). In the idle stage
    of ``scripts/test.sh --ci`` the idle bounds are asserted whatever the load measured."""
    result, _ = soak_run
    assert result.exit_code == 0, result.log[-3000:]
    growth = result.rss_growth_kb()
    assert len(growth) == 5, result.rss_kb
    assert max(growth.values()) < soak.RSS_GROWTH_BOUND_KB, growth
    # the idle stage asserts the idle bounds whatever the load measured (CI's machine is idle
    # then; a failure names the load it ran with)
    rate_fraction, bound = ((soak.RATE_FRACTION, soak.OVERRUN_RATE_BOUND) if idle_stage()
                            else result.realtime_bounds())
    assert result.states_published() >= rate_fraction * 250 * SOAK_SECONDS, (
        result.sim_counts, result.other_load)
    assert result.lost() == {t: 0 for t in soak.PER_STATE_TOPICS}, (result.lost(),
                                                                    result.bag_counts)
    assert result.overrun_rate() < bound, (result.sim_counts, result.other_load)
    assert soak.failures(result) == []


@pytest.mark.deadline('every node stops within 3 s of SIGINT to bringup (docs/ROBUSTNESS.md)')
def test_sigint_stops_every_node_within_3_s_and_finalizes_the_bag(soak_run):
    """SIGINT to bringup: every child ends, bringup exits 0 within 3 s, the bag has its
    Statistics record, and no child pid is left."""
    result, _ = soak_run
    assert result.exit_code == 0 and result.stop_seconds < STOP_DEADLINE, result.stop_seconds
    assert result.survivors == []
    assert result.bag_complete
    match = re.search(r'stopped every child in ([\d.]+) s \(exit codes: (.*)\)', result.log)
    assert match and float(match.group(1)) < STOP_DEADLINE
    assert set(match.group(2).split(', ')) == {
        'mcap_recorder 0', 'effort_controller 0', 'fto_observer 0', 'almega_sim 0'}


def test_children_default_to_localhost_and_are_started_from_argument_lists(soak_run):
    """bringup gives every child ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST when the caller did
    not set it, and starts each child itself (its parent is bringup, not a shell) with
    ``python -m <module> --ros-args --params-file <file>``."""
    result, seen = soak_run
    children = {n: v for n, v in seen.items() if n != 'bringup'}
    assert len(children) == 4, seen
    for name, info in children.items():
        assert info['range'] == b'LOCALHOST', (name, info)
        assert info['ppid'] == result.pids['bringup'], (name, info)
        cmd = info['cmdline']
        assert cmd[0] == sys.executable and cmd[1] == '-m', cmd
        assert cmd[2].startswith('almega_fto_ros.nodes.'), cmd
        assert cmd[3:5] == ['--ros-args', '--params-file'], cmd


@pytest.mark.deadline('every node stops within 3 s of SIGTERM to the group (as systemd stops '
                      'a service; docs/ROBUSTNESS.md)')
def test_sigterm_to_the_process_group_stops_everything_cleanly(tmp_path):
    """SIGTERM to bringup's whole process group (as systemd stops a service): every node ends
    within 3 s, bringup exits 0, the bag is finalized, no child is left."""
    env = ros_env(unique_domain())
    log, bag = tmp_path / 'bringup.log', tmp_path / 'run.mcap'
    proc = start(bringup_cmd('--no-status', '--record', str(bag)), env, log)
    try:
        assert wait_log(log, r'first state published', 90, proc), read(log)[-3000:]
        pids = soak.child_pids(read(log))
        assert wait_log(log, FIRST_COMMAND, 60, proc), read(log)[-3000:]  # stepping
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGTERM)
        code = proc.wait(30)
        elapsed = time.monotonic() - t0
    finally:
        stop(proc)
    text = read(log)
    assert code == 0, text[-3000:]
    assert elapsed < STOP_DEADLINE, elapsed
    assert set(pids) == {'mcap_recorder', 'almega_sim', 'effort_controller', 'fto_observer'}, pids
    assert all(not alive(p) for p in pids.values()), pids
    stats = BagReader(bag).scan()
    assert stats.complete and stats.statistics is not None
    assert 'killed by signal' not in text and 'exited with status' not in text
