"""A ROS user's own deployment on the wire (issue 12): namespaces, the model from
``/robot_description``, a driver's joint states, each node started alone without arguments,
``use_sim_time``. Every check is made by an independent rclpy client (rostest.Collector).
"""

import json
import re
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String

from almega_fto_ros.bench import wire_accuracy as wa
from almega_fto_ros.cli import report
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.estimation.stream import EstimationStream
from almega_fto_ros.core.analysis.evaluation import evaluate, events_from_params
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.scenario import build_detector, build_observer, load_scenario
from almega_fto_ros.nodes.qos import DESCRIPTION_QOS
from almega_fto_ros.recording.reader import read_bag
from almega_fto_ros.resources import resolve_package_uri

from metrics_json import compare_tables
from rostest import Collector, OtherLoad, ros_env, start, stop, unique_domain

NS = 1_000_000_000
UR5 = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _wait(predicate, timeout: float, what: str, log=None) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f'{what} not within {timeout} s'
                                 + (f'\n{log.read_text()[-3000:]}' if log else ''))
        time.sleep(0.05)


# -- 1. two systems in two namespaces on one domain -------------------------------------------


def test_two_namespaces_side_by_side(tmp_path):
    """Two lockstep systems at once on one domain, ``bringup --namespace /left_arm`` and
    ``/right_arm`` with different disturbances, each recorded: each bag holds only its own
    namespace's topics (its own /NS/clock, and the global /diagnostics; ``report`` reads
    it), and each system's
    estimates equal the offline run of its own configuration to 1e-9 N·m for every sample: no
    crosstalk. A
    test client on the same domain sees both systems' estimates under their namespaces."""
    domain = unique_domain()
    arms = {'left_arm': 1.0, 'right_arm': 3.0}  # amplitude of the sine disturbance [N·m]
    col = Collector(domain, {f'/{arm}/fto_observer/external_joint_torques': JointState
                             for arm in arms})
    procs = {}
    try:
        for arm, amplitude in arms.items():
            procs[arm] = start(
                ['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'default', '--mode',
                 'lockstep', '--duration', '0.5', '--no-status', '--namespace', f'/{arm}',
                 '--record', str(tmp_path / f'{arm}.mcap'),
                 '--set', f'almega_sim.disturbance.paper_sin.amplitude={amplitude}',
                 # the observer's first estimate waits for this test's client too (bringup
                 # counts the simulator and the recorder): a run of 0.5 s could end before the
                 # observer's writer had matched the client (seen on a clean CI run)
                 '--set', 'fto_observer.lockstep_readers=[external_joint_torques=3,'
                 'external_torque=1,external_wrench=1,collision=1]'],
                ros_env(domain), tmp_path / f'{arm}.log')
        for arm, proc in procs.items():
            assert proc.wait(240) == 0, (tmp_path / f'{arm}.log').read_text()[-3000:]
    finally:
        for proc in procs.values():
            stop(proc)
        col.close()
    peaks, offline_runs = {}, {}
    for arm, amplitude in arms.items():
        log = (tmp_path / f'{arm}.log').read_text()
        assert 'published = recorded: 501 messages' in log, log[-2000:]
        bag = tmp_path / f'{arm}.mcap'
        topics = {m.topic for m in read_bag(bag)}
        other = next(a for a in arms if a != arm)
        assert not any(t.startswith(f'/{other}/') for t in topics), topics
        assert {f'/{arm}/joint_states', f'/{arm}/clock'} <= topics, topics
        est = {stamp_ns(m.msg): np.array(m.msg.effort)
               for m in read_bag(bag, [f'/{arm}/fto_observer/external_joint_torques'])}
        sc = load_scenario('default', {'almega_sim': {
            'disturbance.paper_sin.amplitude': amplitude}})
        offline = run_closed_loop(sc, duration=0.5)
        offline_runs[arm] = sc, offline
        hat = offline.tau_hat[offline.primary]
        peaks[arm] = float(np.abs(list(est.values())).max())
        assert len(est) == len(offline.t) == 501
        worst = max(float(np.abs(est[int(round(t * NS))] - hat[k]).max())
                    for k, t in enumerate(offline.t))
        assert worst < 1e-9, (arm, worst)
        seen = col.msgs[f'/{arm}/fto_observer/external_joint_torques']
        assert seen, f'the client saw no estimate of /{arm}'
        for m in seen:  # what the client got is this arm's estimate of that state
            np.testing.assert_allclose(m.effort, est[stamp_ns(m)], atol=1e-12)
    # the two systems' estimates differ as their disturbances do (3x), so the checks above
    # could tell one system's messages from the other's
    assert peaks['right_arm'] == pytest.approx(3 * peaks['left_arm'], rel=0.02), peaks
    # report reads a namespaced bag (it finds the one system's namespace in it)
    # with the offline run's metrics (lockstep = offline)
    assert report.main([str(tmp_path / 'left_arm.mcap'), '--no-plot', '--no-progress',
                        '--json', str(tmp_path / 'left.json')]) == 0
    sc, run = offline_runs['left_arm']
    want = evaluate(run.joint_names, run.t, run.q_des, run.q_true, run.tau_d, run.tau_hat,
                    events_from_params(sc.values['almega_sim'], 3), run.collision)
    compare_tables(json.loads((tmp_path / 'left.json').read_text()),
                   {name: table.to_dict() for name, table in want.items()})


# -- 2 + 3. the model from /robot_description, a driver's joint states --------------------------


def _ur5_driver_stream(model, rate_hz=500.0, seconds=0.6, seed=3):
    """A UR5 driver's log: q = 0.3 sin(t) + offsets, stamps with +-20 % jitter and two lost
    states; effort = inverse dynamics - a constant external torque (eq. 1 without friction)."""
    rng = np.random.default_rng(seed)
    h = 1.0 / rate_hz
    t = np.arange(int(seconds * rate_hz)) * h
    t[1:] += rng.uniform(-0.2, 0.2, len(t) - 1) * h
    t = np.delete(t, [150, 151])
    offset = np.array([0.0, -1.2, 1.0, -1.4, -1.5, 0.0])
    q = offset + 0.3 * np.sin(t)[:, None]
    v = 0.3 * np.cos(t)[:, None] * np.ones(6)
    a = -0.3 * np.sin(t)[:, None] * np.ones(6)
    tau_ext = np.array([3.0, -6.0, 4.0, 1.0, -1.0, 0.5])
    effort = np.array([pin.rnea(model.pin_model, model.pin_data, q[k], v[k], a[k]) - tau_ext
                       for k in range(len(t))])
    return np.round(t * NS).astype(np.int64), q, effort, tau_ext


def test_observer_takes_the_model_from_robot_description_and_a_drivers_joint_states(tmp_path):
    """The test publishes a UR5's URDF on /robot_description (transient-local, as
    robot_state_publisher does) and starts fto_observer with no model parameter and no
    joint_names (the UR5's six chain joints by default) and no rate_hz. It then feeds a
    driver's stream: a gripper joint besides the arm's, names in another order, no velocities
    (differentiated), 500 Hz stamps with jitter and a gap. The estimates on the wire equal the
    offline EstimationStream of the same messages to 1e-9 N·m, and converge to the external
    torque the efforts imply."""
    pytest.importorskip('cmeel')
    urdf = Path(resolve_package_uri(UR5)).read_text()
    model = RobotModel.from_urdf_xml(urdf, None)
    stamps, q, effort, tau_ext = _ur5_driver_stream(model)
    # lockstep_readers: the first estimate waits until the observer's writer matched this
    # test's reader (the test sees only its own side matched)
    params = {'fto_observer': {'ros__parameters': {
        'friction': {'coulomb': 0.0, 'viscous': 0.0},
        'collision': {'contact_threshold': 30.0, 'collision_threshold': 40.0},
        'mode': 'lockstep', 'lockstep_readers': ['external_joint_torques=1']}}}
    pfile = tmp_path / 'ur5.yaml'
    pfile.write_text(yaml.safe_dump(params))
    domain = unique_domain()
    col = Collector(domain, {'/fto_observer/external_joint_torques': JointState,
                             '/diagnostics': DiagnosticArray})
    desc = col.node.create_publisher(String, '/robot_description', DESCRIPTION_QOS)
    desc.publish(String(data=urdf))
    pub = col.node.create_publisher(JointState, '/joint_states', 100)
    log = tmp_path / 'observer.log'
    proc = start(['-m', 'almega_fto_ros.nodes.observer_node', '--ros-args', '--params-file',
                  str(pfile)], ros_env(domain), log)
    names = ['wrist_3_joint', 'robotiq_finger_joint', 'shoulder_pan_joint', 'elbow_joint',
             'shoulder_lift_joint', 'wrist_2_joint', 'wrist_1_joint']
    order = [model.joint_names.index(n) if n in model.joint_names else None for n in names]
    try:
        _wait(lambda: pub.get_subscription_count() >= 1 and col.subs[
            '/fto_observer/external_joint_torques'].get_publisher_count() >= 1, 60.0,
            'the observer matched', log)
        sent = 0
        for k in range(len(stamps)):
            msg = JointState(name=names)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamps[k]), NS)
            msg.position = [float(q[k, i]) if i is not None else 0.01 for i in order]
            msg.effort = [float(effort[k, i]) if i is not None else 2.0 for i in order]
            pub.publish(msg)
            sent += 1
            if sent % 10 == 0:  # the first state primes the velocity: one estimate fewer
                _wait(lambda: len(col.msgs['/fto_observer/external_joint_torques'])
                      >= sent - 1, 30.0, f'{sent - 1} estimates', log)
        _wait(lambda: len(col.msgs['/fto_observer/external_joint_torques']) >= sent - 1,
              30.0, 'every estimate', log)
    finally:
        stop(proc)
        col.close()
    text = log.read_text()
    assert 'model from the /robot_description topic' in text, text[-2000:]
    assert "joints ['shoulder_pan_joint', 'shoulder_lift_joint'" in text
    assert 'q_dot from the positions' in text
    got = {stamp_ns(m): np.array(m.effort)
           for m in col.msgs['/fto_observer/external_joint_torques']}
    assert len(got) == len(stamps) - 1
    values = load_scenario('default').values['fto_observer']
    values = dict(values, **{'friction.coulomb': 0.0, 'friction.viscous': 0.0,
                             'collision.contact_threshold': 30.0,
                             'collision.collision_threshold': 40.0})
    offline_model = RobotModel.from_urdf_xml(urdf, None)
    stream = EstimationStream(build_observer(values, offline_model),
                              build_detector(values, 6), 0.0, values['max_gap'],
                              velocity_filter=values['velocity_filter'])
    worst = 0.0
    for k in range(len(stamps)):
        out = stream.push(int(stamps[k]), q[k], None, effort[k])
        if out.used:
            worst = max(worst, float(np.abs(got[int(stamps[k])] - out.tau_hat).max()))
    assert worst < 1e-9, worst
    assert stream.gaps == 1 and stream.states_missed == 2
    np.testing.assert_allclose(got[int(stamps[-1])], tau_ext, atol=0.3)


# -- 4. every node started alone, without arguments ---------------------------------------------


def _alone(module: str, args=()):
    return ['-m', f'almega_fto_ros.nodes.{module}', *(['--ros-args', *args] if args else [])]


@pytest.mark.deadline('the estimate on the wire in real time at 250 Hz: within twice the '
                      'offline maximum on an idle machine (README, docs/TESTING.md)')
def test_each_node_started_alone_without_arguments(tmp_path):
    """``ros2 run almega_fto_ros almega_sim`` / ``effort_controller`` / ``fto_observer`` in
    three processes, no argument at all (the controller and the observer first: they wait for
    the simulator's /robot_description): the packaged configuration runs in real time at the
    rate the machine sustains (250 Hz), inside the joint ranges; the observer never resets,
    the collision flag stays false, and the estimate on the wire matches the ground truth
    as through bringup: within twice the offline run's maximum error on every joint with less
    than 0.3 core of other load (measured over the run), else within the loaded bound of
    bench/wire_accuracy.py (0.79 N·m: a stalled loop under load shakes the arm)."""
    domain = unique_domain()
    col = Collector(domain, {'/fto_observer/external_joint_torques': JointState,
                             '/almega_sim/true_disturbance': JointState,
                             '/joint_states': JointState,
                             '/fto_observer/collision': Bool})
    logs = {m: tmp_path / f'{m}.log' for m in ('controller_node', 'observer_node', 'sim_node')}
    procs = {}
    load = OtherLoad().start()
    try:
        for module in ('controller_node', 'observer_node'):
            procs[module] = start(_alone(module), ros_env(domain), logs[module])
        _wait(lambda: 'waiting for the URDF' in logs['observer_node'].read_text(), 60.0,
              'the observer waiting for /robot_description', logs['observer_node'])
        procs['sim_node'] = start(_alone('sim_node'), ros_env(domain), logs['sim_node'])
        # the client's subscriptions may match seconds after the simulator started (it waits
        # for its controller and observer only): count what the client has seen
        _wait(lambda: min(len(col.msgs['/fto_observer/external_joint_torques']),
                          len(col.msgs['/almega_sim/true_disturbance'])) >= 1250, 120.0,
              '1250 estimates and truths (5 s)', logs['sim_node'])
    finally:  # the simulator first: without its controller the arm would fall (watchdog)
        for proc in reversed(list(procs.values())):
            stop(proc)
        load.stop()
        col.close()
    sim_log = logs['sim_node'].read_text()
    obs_log = logs['observer_node'].read_text()
    assert 'realtime at 250 Hz' in sim_log, sim_log[-2000:]
    assert 'model from the /robot_description topic' in obs_log, obs_log[-2000:]
    assert 'observer reset' not in obs_log, obs_log[-3000:]
    flags = col.msgs['/fto_observer/collision']
    assert len(flags) >= 10 and not any(m.data for m in flags), len(flags)
    truth = {stamp_ns(m): np.array(m.effort) for m in col.msgs['/almega_sim/true_disturbance']}
    pairs = [(np.array(m.effort), truth[stamp_ns(m)])
             for m in col.msgs['/fto_observer/external_joint_torques']
             if stamp_ns(m) in truth and stamp_ns(m) >= NS]
    assert len(pairs) >= 900, len(pairs)
    err = np.array([e - t for e, t in pairs])
    rms, worst = np.sqrt((err ** 2).mean(axis=0)), np.abs(err).max(axis=0)
    bound = wa.bound_for(wa.offline_max_error('default', 250.0, 1.0, 5.0), load.cores)
    print(f'\nnodes alone, 250 Hz real time: {len(pairs)} estimates after 1 s, error RMS '
          f'{np.round(rms, 4)} max {np.round(worst, 4)} N·m, bound {np.round(bound, 4)}, other '
          f'load {load.cores} cores')
    assert rms.max() < 0.1 and np.all(worst <= bound), (rms, worst, bound, load.cores)
    q = np.array([m.position for m in col.msgs['/joint_states']])
    model = RobotModel.from_name('almega16_3axis')
    assert np.all(q >= model.position_lower) and np.all(q <= model.position_upper)


def test_use_sim_time_is_followed_in_lockstep(tmp_path):
    """Each node started alone in lockstep with ``use_sim_time:=true``: the system runs
    (timers of the start handshake and the diagnostics are on the wall clock, so nothing
    waits for a /clock that is not published yet), and the nodes' clocks follow /clock: the
    observer's and the controller's diagnostics carry simulation-time stamps.

    The simulator starts paused and is released once this test has received both nodes'
    diagnostics (stamped 0 before any /clock): their 1 Hz ticks during the run (at least
    2.7 s of wall time) then reach it. Without that a run over in a few seconds could end
    before a diagnostics writer had matched this test's reader (one of five clean CI runs
    missed the controller's, 2026-12-25)."""
    domain = unique_domain()
    col = Collector(domain, {'/diagnostics': DiagnosticArray})
    common = ['-p', 'mode:=lockstep', '-p', 'use_sim_time:=true']
    logs = {m: tmp_path / f'{m}.log' for m in ('controller_node', 'observer_node', 'sim_node')}
    procs = {}
    try:
        for module in ('controller_node', 'observer_node'):
            procs[module] = start(_alone(module, common), ros_env(domain), logs[module])
        procs['sim_node'] = start(_alone('sim_node', common + ['-p', 'duration:=4.0', '-p',
                                                               'start_paused:=true']),
                                  ros_env(domain), logs['sim_node'])
        with col.arrived:
            assert col.arrived.wait_for(lambda: {'/fto_observer', '/effort_controller'} <= {
                s.name for m in col.msgs['/diagnostics'] for s in m.status}, 120), {
                    k: v.read_text()[-1000:] for k, v in logs.items()}
        assert col.trigger('/almega_sim/start') is not None, logs['sim_node'].read_text()
        assert procs['sim_node'].wait(180) == 0, logs['sim_node'].read_text()[-2000:]
    finally:
        for proc in procs.values():
            stop(proc)
        col.close()
    assert 'run complete: 4000 steps' in logs['sim_node'].read_text()
    stamps = {s.name: stamp_ns(m) for m in col.msgs['/diagnostics'] for s in m.status}
    for node in ('/fto_observer', '/effort_controller'):
        assert node in stamps, stamps
        assert 0 < stamps[node] <= 4 * NS, (node, stamps[node])  # sim time, not 1.8e18 ns
    assert re.search(r'lockstep at 1000 Hz', logs['sim_node'].read_text())
