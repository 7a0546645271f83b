"""Robustness of the ROS system: faults, restarts, watchdogs, bad configuration (the
observer's input, the soak and the stops are test_load_and_shutdown.py's).

Each case of docs/ROBUSTNESS.md that is not covered elsewhere is tested here or there (the
table names the test). Every ROS process runs in its own domain with localhost discovery and
is stopped in a finally (``rostest``).
"""

import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from almega_fto_ros.core import params as P
from almega_fto_ros.core.estimation.stream import build_stream
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.scenario import build_model, load_scenario
from almega_fto_ros.nodes.diagnostics import TickMonitor
from almega_fto_ros.recording.reader import BagReader, read_bag
from almega_fto_ros.system.supervisor import check_bag

import soak
from rostest import Collector, OtherLoad, ros_env, start, stop, unique_domain
from robustness_support import (alive, bringup_cmd, diag_status, FIRST_COMMAND, level_of, NAMES,
                                node_cmd, NS, params_file, read, stamp_ns, values_of,
                                wait_log, wait_matched, wait_status)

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

    def fake_supervise(args, cmds, env, *rest, **kwargs):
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

@pytest.mark.realtime
def test_killed_child_is_named_with_its_signal_and_bringup_exits_1(tmp_path):
    """kill -9 of each node in turn (one bringup per node, run side by side) during a real-time
    run: bringup names the child, its pid and the signal, stops the others and exits 1. A
    fourth run, with ``--record``, has bringup itself killed with SIGKILL: every child ends
    anyway (SIGTERM from the kernel, ``supervisor.DIE_WITH_PARENT``) and the recorder
    finishes the bag (complete, with the states)."""
    runs, pids = {}, {}
    bag = tmp_path / 'killed.mcap'
    try:
        for name in ('almega_sim', 'effort_controller', 'fto_observer', 'bringup'):
            log = tmp_path / f'{name}.log'
            extra = ['--record', str(bag)] if name == 'bringup' else []
            runs[name] = (start(bringup_cmd('--no-status', '--rate', '100', *extra),
                                ros_env(unique_domain()), log), log)
        for name, (proc, log) in runs.items():
            assert wait_log(log, r'first state published', 60, proc), read(log)[-2000:]
            pids[name] = soak.child_pids(read(log))
        for name, (proc, log) in runs.items():  # the loop is closed: the arm steps
            assert wait_log(log, FIRST_COMMAND, 60, proc), read(log)[-2000:]
        for name, (proc, _) in runs.items():
            os.kill(proc.pid if name == 'bringup' else pids[name][name], signal.SIGKILL)
        codes = {name: proc.wait(30) for name, (proc, _) in runs.items()}
        end = time.monotonic() + 30
        while any(alive(p) for p in pids['bringup'].values()) and time.monotonic() < end:
            time.sleep(0.05)       # the orphans' SIGTERM stop (the recorder's, up to 15 s)
    finally:
        for proc, _ in runs.values():
            stop(proc)
        left = [p for pid in pids.values() for p in pid.values() if alive(p)]
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert not left, f'children left running: {left}'
    for name, (_, log) in runs.items():
        text = read(log)
        if name == 'bringup':
            assert codes[name] == -signal.SIGKILL, text[-2000:]
            assert set(pids[name]) == {'almega_sim', 'effort_controller', 'fto_observer',
                                       'mcap_recorder'}, pids
            complete, states = check_bag(bag)
            assert complete and states > 0, (complete, states)
            continue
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
    load = OtherLoad().start()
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
        load.stop()
        col.close()
    return {'log': read(log), 'code': code, 'pids': pids, 'old': old, 'events': events,
            'bag': bag, 'load': load}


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


def _initialised_at(log: str) -> List[Tuple[int, int]]:
    """Return (offset in the log, stamp [ns]) of each state the observer says it
    (re)initialised from, in log order."""
    return [(m.start(), int(round(float(m.group(1)) * 250)) * NS // 250) for m in
            re.finditer(r'\[fto_observer\].*observer initialised from the state at t = (\S+) s',
                        log)]


def _windows(log: str) -> List[Tuple[int, Optional[int]]]:
    """Return the two spans the restart test compares, as (first stamp, end stamp or None)
    [ns]: from the restarted observer's first initialisation, and from the restarted
    simulator's first state (t = 0), each up to the observer's next initialisation. A gap of
    more than ``max_gap`` in the states the observer received (a stall of the loaded machine
    while a killed node restarts) re-initialises it too: it ends a span."""
    starts = _initialised_at(log)
    spans = []
    for name in ('fto_observer', 'almega_sim'):
        at = log.index(f'restarted {name} (pid')
        i = next(k for k, (offset, _) in enumerate(starts) if offset > at)
        nxt = starts[i + 1][1] if i + 1 < len(starts) else None
        spans.append((starts[i][1], nxt if nxt is not None and nxt > starts[i][1] else None))
    assert spans[1][0] == 0, starts  # the restarted simulator starts again at t = 0
    return spans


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


def _replay_session(session: dict, start_ns: int, node: Dict[int, np.ndarray],
                    end_ns: Optional[int] = None) -> Tuple[Dict[int, np.ndarray], int]:
    """Push the session's recorded states from ``start_ns`` on through a fresh observer of the
    restart run's parameters: what the restarted fto_observer computed from the states it got.
    A state in the span of the node's recorded estimates without an estimate of its own is one
    the node did not receive (a restarted node can miss a state while its match completes; it
    bridges the gap): the replay leaves it out too. Stops at the first gap of the recording
    and at ``end_ns`` (the node's next initialisation). Returns (estimates by stamp, the
    states left out)."""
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
        ended = end_ns is not None and ns >= end_ns
        if ended or (last is not None and ns - last > 1.5 * NS / 250):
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


@pytest.mark.deadline('a restarted observer re-converges within 100 ms in real time '
                      '(docs/ROBUSTNESS.md)')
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
    than the sampled observer follows, see docs/ROBUSTNESS.md; with more other load than CI's
    one busy core, :data:`rostest.CI_LOAD`, the bound of each sample is 10 %.)"""
    run = restart_run
    load = run['load']
    first, second = _bag_sessions(run['bag'])
    (start_1, end_1), (start_2, end_2) = _windows(run['log'])
    missed_before = 0  # the restarted process counts from zero; session 2 adds to it
    for session, start_ns, end_ns in ((first, start_1, end_1), (second, start_2, end_2)):
        truth = {stamp_ns(m.msg): np.array(m.msg.effort)
                 for m in session['/almega_sim/true_disturbance']}
        node = {stamp_ns(m.msg): np.array(m.msg.effort)
                for m in session['/fto_observer/external_joint_torques']
                if start_ns <= stamp_ns(m.msg) < (end_ns or np.inf)}
        replayed, left_out = _replay_session(session, start_ns, node, end_ns)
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
        assert early.max() <= load.bound(2.5, 5.0) * CONVERGED_FRACTION, (
            start_ns / NS, early, f'other load {load.cores} cores')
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

@pytest.mark.realtime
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
