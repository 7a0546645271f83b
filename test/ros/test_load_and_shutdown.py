"""The observer's input (timeout, gap bridging, long gaps, a burst), the soak and the stops
after SIGINT and SIGTERM (docs/ROBUSTNESS.md names each test).

The long soak is ``test/soak.py --minutes 10``; the suite runs the same code for
:data:`SOAK_SECONDS`. Every ROS process runs in its own domain with localhost discovery and is
stopped in a finally (``rostest``).
"""

import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.recording.reader import BagReader

import soak
from rostest import (assert_idle, CI_LOAD, Collector, idle_stage, OtherLoad, ros_env, start, stop,
                     unique_domain)
from robustness_support import (alive, bringup_cmd, FIRST_COMMAND, level_of, NAMES, node_cmd, NS,
                                params_file, read, stamp_ns, values_of, wait_log, wait_matched)

#: Length of the in-suite soak after the first state [s] (ALMEGA_SOAK_SECONDS overrides).
SOAK_SECONDS = float(os.environ.get('ALMEGA_SOAK_SECONDS', '15'))
#: Stop deadline of every node after SIGINT/SIGTERM to bringup [s].
STOP_DEADLINE = 3.0
#: ... and with more other load than CI's one busy core (rostest.CI_LOAD) [s]: every node
#: still stops by itself, later (bringup sends SIGKILL after 2.5 s to a node, 15 s to the
#: recorder: a kill shows in the exit codes, which the tests check).
LOADED_STOP_DEADLINE = 8.0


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


@pytest.mark.deadline('the real-time rate at 250 Hz with recording (docs/ROBUSTNESS.md, "Load")')
def test_soak_memory_is_flat_nothing_is_lost_and_overruns_are_rare(soak_run):
    """At 250 Hz with recording: every process's VmRSS grows less than 5 MB after a 5 s
    warm-up; the bag holds every state the simulator published (its final counts). The
    real-time figures depend on the machine's other load (measured over the run): with less
    than 0.3 core taken by other processes, at least 80 % of the rate and fewer than 10 % of
    the ticks more than one period late; with more (CI's load mode keeps one core busy), 40 %
    and 50 % (the system keeps running, nothing is lost, memory stays flat). In the idle stage
    of ``scripts/test.sh --ci`` the idle bounds are asserted whatever the load measured."""
    result, _ = soak_run
    assert_idle(result.other_load, 'the soak')  # the idle stage's claim needs idleness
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
    """SIGINT to bringup: every child ends, bringup exits 0 within 3 s (8 s with more other
    load than CI's one busy core: rostest.CI_LOAD), the bag has its Statistics record, and no
    child pid is left."""
    result, _ = soak_run
    deadline = (STOP_DEADLINE if idle_stage() or result.other_load <= CI_LOAD
                else LOADED_STOP_DEADLINE)
    assert result.exit_code == 0 and result.stop_seconds < deadline, (
        result.stop_seconds, f'other load {result.other_load} cores')
    assert result.survivors == []
    assert result.bag_complete
    match = re.search(r'stopped every child in ([\d.]+) s \(exit codes: (.*)\)', result.log)
    assert match and float(match.group(1)) < deadline, (match, result.other_load)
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
    within 3 s (8 s with more other load than CI's one busy core: rostest.CI_LOAD), bringup
    exits 0, the bag is finalized, no child is left."""
    env = ros_env(unique_domain())
    log, bag = tmp_path / 'bringup.log', tmp_path / 'run.mcap'
    load = OtherLoad().start()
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
        load.stop()
    text = read(log)
    assert code == 0, text[-3000:]
    assert elapsed < load.bound(STOP_DEADLINE, LOADED_STOP_DEADLINE), (elapsed, load.cores)
    assert set(pids) == {'mcap_recorder', 'almega_sim', 'effort_controller', 'fto_observer'}, pids
    assert all(not alive(p) for p in pids.values()), pids
    stats = BagReader(bag).scan()
    assert stats.complete and stats.statistics is not None
    assert 'killed by signal' not in text and 'exited with status' not in text
