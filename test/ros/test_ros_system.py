"""The ROS 2 system through bringup: lockstep equals simulate, topics, real time, bad input."""

import re
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording.reader import read_bag

from rostest import (GATE, Collector, OtherLoad, ros_env, start, start_paused_bringup, stop,
                     unique_domain)

NS = 1_000_000_000
TOPICS = {
    '/joint_states': JointState,
    '/effort_controller/commands': Float64MultiArray,
    '/fto_observer/external_torque': Float64MultiArray,
    '/fto_observer/external_joint_torques': JointState,
    '/fto_observer/external_wrench': WrenchStamped,
    '/fto_observer/collision': Bool,
    '/almega_sim/true_disturbance': JointState,
    '/diagnostics': DiagnosticArray,
    '/clock': Clock,
}


def stamp_ns(msg) -> int:
    """Return a message's header stamp in ns."""
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


@pytest.fixture(scope='module')
def lockstep_run(tmp_path_factory):
    """One lockstep run of the paper scenario (1.5 s at 1 kHz) seen by a test subscriber.

    The subscriber gates the run (``lockstep_gates``, issue 13): on a busy machine the
    simulator waits for it as it waits for the controller and the observer, so it sees every
    message of every topic.

    The simulator starts paused and this test releases it (``~/start``) once its own
    subscriptions are matched to every publisher (discovery can stall for seconds on two busy
    cores), plus the simulator's settle time for the publishers' side of those matches. A run
    that the subscriber still joined late (first estimate not at t = 0) is repeated once on a
    fresh domain: the run is deterministic, so this concerns only the test's view of it.
    """
    for attempt in range(2):
        tmp = tmp_path_factory.mktemp('lockstep')
        domain = unique_domain()
        col = Collector(domain, TOPICS, progress_every=5)
        proc = start(['-m', 'almega_fto_ros.cli.bringup', '--mode', 'lockstep', '--duration',
                      '1.5', '--no-status', '--set', 'almega_sim.wait_subscribers=3',
                      '--set', 'almega_sim.start_paused=true',
                      '--set', 'almega_sim.start_settle=1.0', '--set', GATE],
                     ros_env(domain), tmp / 'bringup.log')
        try:
            col.wait_matched(60.0)
            col.trigger('/almega_sim/start')
            proc.wait(120)
            col.wait_for('/fto_observer/external_joint_torques', 1501, 5.0)
        finally:
            code = stop(proc)
            col.close()
        est = col.msgs['/fto_observer/external_joint_torques']
        if est and stamp_ns(est[0]) == 0 and len(col.msgs['/joint_states']) == 1501:
            break
    return code, col.msgs, (tmp / 'bringup.log').read_text()


def test_lockstep_run_completes(lockstep_run):
    """bringup in lockstep ends by itself with exit status 0 and says so."""
    code, _, log = lockstep_run
    assert code == 0, log[-3000:]
    assert 'lockstep run complete' in log


def test_lockstep_estimates_equal_simulate_sample_for_sample(lockstep_run):
    """Every estimate of the ROS run equals the offline simulate run of the same config to
    1e-9 N·m, matched by stamp, for all 1501 samples (no loss, same numbers)."""
    _, msgs, _ = lockstep_run
    offline = run_closed_loop(load_scenario('paper_table1'), duration=1.5)
    hat = offline.tau_hat[offline.primary]
    est = {stamp_ns(m): np.array(m.effort) for m in msgs['/fto_observer/external_joint_torques']}
    assert len(est) == len(offline.t) == 1501
    worst = 0.0
    for k, t in enumerate(offline.t):
        worst = max(worst, np.abs(est[int(round(t * NS))] - hat[k]).max())
    assert worst < 1e-9, worst
    states = {stamp_ns(m): m for m in msgs['/joint_states']}
    np.testing.assert_allclose(states[NS].position, offline.q[1000], atol=1e-9)
    truth = {stamp_ns(m): m for m in msgs['/almega_sim/true_disturbance']}
    np.testing.assert_allclose(truth[NS].effort, offline.tau_d[1000], atol=1e-12)


def test_a_slow_gated_consumer_gets_every_message_of_a_lockstep_run(tmp_path):
    """A consumer ten times slower than the system (2 ms per message, ~8 messages per state)
    that gates the run (``lockstep_gates``) receives every message of every per-sample topic:
    the simulator waited for it (``gate_waits`` > 0 in its final counts) instead of letting
    the publishers' keep-last 100 history wrap."""
    domain = unique_domain()
    topics = {t: TOPICS[t] for t in ('/joint_states', '/almega_sim/true_disturbance',
                                     '/effort_controller/commands',
                                     '/fto_observer/external_joint_torques',
                                     '/fto_observer/external_torque')}
    col = Collector(domain, topics, progress_every=5, delay=0.002)
    # the writers' first messages wait for this test's readers too (bringup counts its own)
    readers = ['--set', 'almega_sim.lockstep_readers=[true_disturbance=2]',
               '--set', 'effort_controller.lockstep_readers=[commands=2]',
               '--set', 'fto_observer.lockstep_readers=[external_joint_torques=2,'
               'external_torque=1]']
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--mode', 'lockstep', '--duration',
                  '0.3', '--no-status', '--set', 'almega_sim.wait_subscribers=3',
                  '--set', 'almega_sim.start_paused=true', '--set', GATE] + readers,
                 ros_env(domain), tmp_path / 'bringup.log')
    try:
        assert col.wait_matched(60.0), 'the test subscriber was not matched in 60 s'
        response = col.trigger('/almega_sim/start')
        assert response is not None and response.success, response
        assert proc.wait(180) == 0
        for topic in topics:
            assert col.wait_for(topic, 301, 30.0), (topic, len(col.msgs[topic]))
    finally:
        code = stop(proc)
        col.close()
    log = (tmp_path / 'bringup.log').read_text()
    assert code == 0, log[-3000:]
    grid = [k * NS // 1000 for k in range(301)]
    for topic in topics:
        assert len(col.msgs[topic]) == 301, (topic, len(col.msgs[topic]))
        if topics[topic] is JointState:  # stamped: every state, in order
            assert [stamp_ns(m) for m in col.msgs[topic]] == grid, topic
    waits = re.search(r'final counts: .*gate_waits=(\d+)', log)
    assert waits and int(waits.group(1)) > 0, log[-2000:]


def test_every_topic_has_the_right_type_names_and_stamps(lockstep_run):
    """Each topic of docs/ROS.md, "Topics" carries messages; names, layout, frame and stamps
    agree."""
    _, msgs, _ = lockstep_run
    for topic in TOPICS:
        assert msgs[topic], f'no message on {topic}'
    names = ['joint_1', 'joint_2', 'joint_3']
    js = msgs['/joint_states']
    assert all(list(m.name) == names for m in js)
    assert all(len(m.position) == len(m.velocity) == len(m.effort) == 3 for m in js)
    state_stamps = [stamp_ns(m) for m in js]
    assert state_stamps == sorted(state_stamps) and len(set(state_stamps)) == len(js)
    est_stamps = {stamp_ns(m) for m in msgs['/fto_observer/external_joint_torques']}
    wrench_stamps = {stamp_ns(m) for m in msgs['/fto_observer/external_wrench']}
    assert est_stamps == set(state_stamps) == wrench_stamps
    assert all(m.header.frame_id == 'base_link' for m in msgs['/fto_observer/external_wrench'])
    torque = msgs['/fto_observer/external_torque'][-1]
    assert torque.layout.dim[0].label == 'joints' and torque.layout.dim[0].size == 3
    assert len(msgs['/effort_controller/commands'][-1].data) == 3
    assert msgs['/fto_observer/collision'][-1].data is False
    assert msgs['/clock'][-1].clock.sec == 1
    diag_names = {s.name for m in msgs['/diagnostics'] for s in m.status}
    assert {'/almega_sim', '/effort_controller', '/fto_observer'} <= diag_names


#: The collision scenario's tool-force contact starts here [ns].
CONTACT_NS = 3 * NS


@pytest.mark.deadline('real time at 250 Hz: the observer estimates every state and flags a '
                      'collision within 50 ms (README)')
def test_realtime_collision_is_flagged_and_estimates_keep_up(tmp_path):
    """Real time at the default rate: estimates for >= 99 % of the published states, and the
    collision flag rises within 50 ms of the start of the collision scenario's tool-force
    contact (at 3.0 s), not before. Both are real-time figures: with more other load than CI's
    one busy core (:data:`rostest.CI_LOAD`, measured over the run) the bounds are 90 % and
    200 ms (the run goes on, late).

    The simulator waits for the observer and the controller before its first state (so they
    see every state); it starts paused, and the test releases it (``~/start``) once its own
    subscriber is matched to every publisher (discovery stalls of ~2 s were seen on two busy
    cores), so the test sees the run from its first state.
    """
    domain = unique_domain()
    col = Collector(domain, {k: TOPICS[k] for k in ('/joint_states', '/fto_observer/collision',
                                                    '/fto_observer/external_joint_torques')})
    with OtherLoad() as load:
        proc = start_paused_bringup(col, ['--scenario', 'collision'], ros_env(domain),
                                    tmp_path / 'bringup.log')
        try:
            # run until 5 s of simulated time (the collision is at 3.0-3.2 s), whatever the
            # start-up time of the processes
            end = time.monotonic() + 60
            while time.monotonic() < end and proc.poll() is None:
                with col.lock:
                    js = col.msgs['/joint_states']
                    last = stamp_ns(js[-1]) if js else -1
                if last >= 5 * NS:
                    break
                time.sleep(0.05)
            again = col.trigger('/almega_sim/start', 10.0)
        finally:
            code = stop(proc)
            col.close()
    log = (tmp_path / 'bringup.log').read_text()
    assert code == 0, log[-3000:]
    assert again is not None and not again.success and again.message == 'already started'
    states = {stamp_ns(m) for m in col.msgs['/joint_states']}
    est = {stamp_ns(m) for m in col.msgs['/fto_observer/external_joint_torques']}
    assert min(states) == 0 and len(states) >= 1000, (min(states), len(states))
    assert len(est & states) >= load.bound(0.99, 0.9) * len(states), (
        len(est & states), len(states), f'other load {load.cores} cores')
    # each flag belongs to the latest estimate received before it (a flag published right
    # after its estimate may overtake it by one: at most one sample early)
    flags = col.msgs['/fto_observer/collision']
    topic = '/fto_observer/external_joint_torques'
    estimates = list(zip(col.arrival[topic], (stamp_ns(m) for m in col.msgs[topic])))
    at = [max((s for a, s in estimates if a < arrived), default=-1)
          for arrived in col.arrival['/fto_observer/collision']]
    assert len(flags) == len(at) > 1 and not flags[0].data, len(flags)
    first = next((i for i, m in enumerate(flags) if m.data), None)
    assert first is not None, 'collision never flagged'
    # none before the contact: the flags of the estimates before 3.0 s, two seconds of them,
    # are all false
    before = [m.data for m, s in zip(flags, at) if s < CONTACT_NS]
    assert len(before) > 100 and not any(before), (len(before), sum(before))
    # the contact starts at 3.0 s; the offline run at 250 Hz flags it at 3.008 s
    latest = CONTACT_NS + load.bound(50_000_000, 200_000_000)
    assert CONTACT_NS <= at[first] <= latest, (at[first], at[first - 1], load.cores)


def test_almega16_lockstep_through_bringup_equals_simulate(tmp_path):
    """The 6-axis scenario through the ROS system (issue 12, item 6): ``bringup --scenario
    almega16`` in lockstep, recorded, gives the offline run's estimates on all six joints for
    every one of its 301 samples (1e-9 N·m); an independent client on the wire receives the
    same six-joint estimates."""
    bag = tmp_path / 'almega16.mcap'
    domain = unique_domain()
    col = Collector(domain, {'/fto_observer/external_joint_torques': JointState})
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'almega16', '--mode',
                  'lockstep', '--duration', '0.3', '--no-status', '--record', str(bag),
                  '--set', 'almega_sim.start_paused=true'],
                 ros_env(domain), tmp_path / 'bringup.log')
    try:  # the run starts once the client is matched to the observer
        assert col.wait_matched(120.0), 'the client was not matched in 120 s'
        response = col.trigger('/almega_sim/start', timeout=120.0)
        assert response is not None and response.success, response
        proc.wait(180)
    finally:
        code = stop(proc)
        col.close()
    log = (tmp_path / 'bringup.log').read_text()
    assert code == 0, log[-3000:]
    assert 'published = recorded: 301 messages' in log, log[-2000:]
    est = {stamp_ns(m.msg): np.array(m.msg.effort)
           for m in read_bag(bag, ['/fto_observer/external_joint_torques'])}
    offline = run_closed_loop(load_scenario('almega16'), duration=0.3)
    hat = offline.tau_hat[offline.primary]
    assert len(est) == len(offline.t) == 301 and hat.shape[1] == 6
    worst = max(float(np.abs(est[int(round(t * NS))] - hat[k]).max())
                for k, t in enumerate(offline.t))
    assert worst < 1e-9, worst
    seen = col.msgs['/fto_observer/external_joint_torques']
    assert seen and all(len(m.effort) == 6 for m in seen), len(seen)
    for m in seen:  # the client's view of the wire: the same numbers
        np.testing.assert_allclose(m.effort, est[stamp_ns(m)], atol=1e-12)
