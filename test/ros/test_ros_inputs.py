"""Bad input on the wire: rejected, counted in diagnostics, the node keeps running.

The observer and the simulator run as real processes; the test publishes crafted messages.
"""

import time
from pathlib import Path
from typing import List, Tuple

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.stream import EstimationStream
from almega_fto_ros.core.params import node_params
from almega_fto_ros.core.scenario import build_model, build_observer, load_scenario

from robustness_support import wait_log
from rostest import ROOT, Collector, ros_env, start, stop, unique_domain

NS = 1_000_000_000
NAMES = ['joint_1', 'joint_2', 'joint_3']
PARAMS = ['--ros-args', '--params-file', str(ROOT / 'config' / 'almega_fto.yaml'),
          '--params-file', str(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml')]


def diag_values(col, node: str) -> dict:
    """Return the key-values of the newest diagnostics status of ``node``."""
    for msg in reversed(col.msgs['/diagnostics']):
        for status in msg.status:
            if status.name == node:
                return {kv.key: kv.value for kv in status.values}
    return {}


def wait_diag(col, node, key, predicate, timeout=6.0):
    """Wait until the node's diagnostics value ``key`` satisfies ``predicate``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        values = diag_values(col, node)
        if key in values and predicate(values[key]):
            return values
        time.sleep(0.1)
    return diag_values(col, node)


def wait_running(col, node: str, timeout: float = 30.0) -> bool:
    """Wait for the first diagnostics status of ``node`` received by the test node."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with col.lock:
            if diag_values(col, node):
                return True
        time.sleep(0.05)
    return False


def call_service(client, request, timeout: float = 10.0):
    """Call ``client`` and wait for its answer (the collector's thread spins the node)."""
    future = client.call_async(request)
    end = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < end, f'no answer from {client.srv_name}'
        time.sleep(0.02)
    return future.result()


def parameter_setter(node, target: str):
    """Return ``set_param(name, value)``: one SetParameters call on the node ``target`` (e.g.
    ``/almega_sim``) returning its SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    setter = node.create_client(SetParameters, f'{target}/set_parameters')
    assert setter.wait_for_service(10.0), f'{target}/set_parameters'

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return call_service(setter, req).results[0]
    return set_param


def state(k, names=NAMES, q=None, v=None, effort=None):
    """A JointState at sample k of a 1 kHz stream."""
    msg = JointState(name=list(names))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, NS)
    msg.position = list(q if q is not None else [0.1, 0.2, 0.3])
    msg.velocity = list(v if v is not None else [0.0, 0.1, -0.1])
    msg.effort = list(effort if effort is not None else [10.0, 200.0, 40.0])
    return msg


@pytest.fixture
def observer(tmp_path):
    """A running fto_observer and a test node that publishes states and reads its outputs."""
    domain = unique_domain()
    col = Collector(domain, {'/diagnostics': DiagnosticArray,
                             '/fto_observer/external_joint_torques': JointState})
    pub = col.node.create_publisher(JointState, '/joint_states', 100)
    proc = start(['-m', 'almega_fto_ros.nodes.observer_node'] + PARAMS, ros_env(domain),
                 tmp_path / 'observer.log')
    try:
        end = time.monotonic() + 20
        while pub.get_subscription_count() < 1 or not col.subs[
                '/fto_observer/external_joint_torques'].get_publisher_count():
            assert time.monotonic() < end, (tmp_path / 'observer.log').read_text()
            time.sleep(0.1)
        # the observer runs and its outputs reach the test: its first diagnostics (the test
        # checks exact streams from stamp 0, so no probe state is sent)
        assert wait_running(col, '/fto_observer'), (tmp_path / 'observer.log').read_text()
        yield col, pub, proc
    finally:
        stop(proc)
        col.close()


def test_bad_states_are_rejected_counted_and_reordered_names_mapped(observer):
    """NaN, wrong lengths, missing/duplicated names are rejected and counted; reordered names
    are mapped (the estimate equals an in-order feed); a state without velocities is taken (it
    primes the position difference, test_deployment has such streams), not rejected; the node
    keeps running with finite estimates."""
    col, pub, proc = observer
    q = [[0.1, 0.2, 0.3], [0.1001, 0.2002, 0.2999], [0.1002, 0.2004, 0.2998]]
    v = [[0.1, 0.2, -0.1], [0.1, 0.2, -0.1], [0.1, 0.2, -0.1]]
    tau = [[10.0, 200.0, 40.0], [11.0, 201.0, 41.0], [12.0, 202.0, 42.0]]
    pub.publish(state(0, q=q[0], v=v[0], effort=tau[0]))
    bad = [
        state(1, q=[float('nan'), 0.2, 0.3]),
        state(1, v=[0.0, float('inf'), 0.0]),
        state(1, effort=[1.0, 2.0]),
        state(1, names=['joint_1', 'joint_2', 'joint_9']),
        state(1, names=['joint_1', 'joint_2']),
        state(1, names=['joint_1', 'joint_1', 'joint_3']),
    ]
    for msg in bad:
        pub.publish(msg)
    empty_v = state(1)
    empty_v.velocity = []
    pub.publish(empty_v)
    order = [2, 0, 1]  # names in another order: must be mapped, not rejected
    pub.publish(state(1, names=[NAMES[i] for i in order], q=[q[1][i] for i in order],
                      v=[v[1][i] for i in order], effort=[tau[1][i] for i in order]))
    pub.publish(state(2, q=q[2], v=v[2], effort=tau[2]))
    assert col.wait_for('/fto_observer/external_joint_torques', 3, 5.0)
    values = wait_diag(col, '/fto_observer', 'rejected_inputs', lambda x: int(x) >= len(bad))
    assert int(values['rejected_inputs']) == len(bad), values
    assert proc.poll() is None
    est = col.msgs['/fto_observer/external_joint_torques']
    assert [m.header.stamp.nanosec for m in est] == [0, 1_000_000, 2_000_000]
    sc = load_scenario('paper_table1')
    ref = build_observer(sc.values['fto_observer'], build_model(sc.values['fto_observer']))
    ref.reset(np.array(q[0]), np.array(v[0]))
    for k in (1, 2):
        ref.update(np.array(q[k]), np.array(v[k]), np.array(tau[k]), 1e-3)
    assert np.all(np.isfinite(est[-1].effort))
    np.testing.assert_allclose(est[-1].effort, ref.tau_d_hat, atol=1e-9)


def test_stamp_going_backwards_resets_the_observer(observer):
    """A stamp that goes backwards (simulator restarted) resets the observer, which says so in
    diagnostics and keeps estimating."""
    col, pub, proc = observer
    for k in (0, 1, 2, 0, 1):
        pub.publish(state(k))
    ok = col.wait_for('/fto_observer/external_joint_torques', 5, 5.0)
    assert ok, ([m.header.stamp.nanosec for m in col.msgs['/fto_observer/external_joint_torques']],
                diag_values(col, '/fto_observer'))
    values = wait_diag(col, '/fto_observer', 'resets', lambda x: int(x) >= 1)
    assert int(values['resets']) == 1
    assert int(values['rejected_inputs']) == 0
    assert proc.poll() is None


def test_one_outlier_stamp_is_rejected_and_the_latch_holds(observer, tmp_path):
    """A state stamped 3.3 s ahead among 1 kHz states, after a push latched a collision: the
    running node rejects that one state (``stamp_outliers``), resets nothing, keeps the latch,
    and publishes for every other state what the offline stream computes."""
    col, pub, proc = observer
    sc = load_scenario('paper_table1')
    values = sc.values['fto_observer']
    model = build_model(values)
    q = np.array([0.1, 0.2, 0.3])
    G = model.gravity(q)
    N, bad = 300, 200
    stamps = [k * 1_000_000 for k in range(N)]
    stamps[bad] += 3_300_000_000
    efforts = [G - (np.array([0.0, 30.0, 0.0]) if 100 <= k < 150 else 0.0) for k in range(N)]
    for k in range(N):
        msg = state(0, q=q, v=[0.0, 0.0, 0.0], effort=efforts[k])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamps[k], NS)
        pub.publish(msg)
        if k % 50 == 49:      # within the queues' depth (100): wait for the estimates
            assert col.wait_for('/fto_observer/external_joint_torques', k - int(k > bad), 20.0)
    assert col.wait_for('/fto_observer/external_joint_torques', N - 1, 20.0)
    values_diag = wait_diag(col, '/fto_observer', 'stamp_outliers', lambda x: int(x) >= 1)
    assert int(values_diag['stamp_outliers']) == 1, values_diag
    for key in ('resets', 'gap_resets', 'restarts_detected'):
        assert int(values_diag[key]) == 0, values_diag
    assert values_diag['collision'] == 'True', values_diag
    assert int(values_diag['rejected_inputs']) == 1
    assert proc.poll() is None
    est = col.msgs['/fto_observer/external_joint_torques']
    got = [m.header.stamp.sec * NS + m.header.stamp.nanosec for m in est]
    assert got == stamps[:bad] + stamps[bad + 1:]
    ref = EstimationStream(build_observer(values, build_model(values)),
                           CollisionDetector.from_params(3, 1e9, 1e9), values['rate_hz'],
                           values['max_gap'])
    expected = []
    for k in range(N):
        out = ref.push(stamps[k], q, np.zeros(3), efforts[k])
        expected += [o.tau_hat for o in (out.earlier, out) if o is not None and o.used]
    np.testing.assert_allclose([m.effort for m in est], expected, rtol=0, atol=1e-9)
    log = (tmp_path / 'observer.log').read_text()
    assert 'observer reset' not in log and 'outlier stamp' in log


def test_simulator_rejects_bad_commands(tmp_path):
    """Commands of the wrong length or with NaN are rejected and counted by almega_sim; a
    valid command is accepted."""
    domain = unique_domain()
    col = Collector(domain, {'/diagnostics': DiagnosticArray, '/joint_states': JointState})
    pub = col.node.create_publisher(Float64MultiArray, '/effort_controller/commands', 100)
    proc = start(['-m', 'almega_fto_ros.nodes.sim_node'] + PARAMS +
                 ['-p', 'wait_subscribers:=1', '-p', 'rate_hz:=100.0'], ros_env(domain),
                 tmp_path / 'sim.log')
    try:
        end = time.monotonic() + 20
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < end, (tmp_path / 'sim.log').read_text()
            time.sleep(0.1)
        assert wait_running(col, '/almega_sim'), (tmp_path / 'sim.log').read_text()
        for data in ([1.0, 2.0], [1.0, float('nan'), 0.0], [0.0, 0.0, 0.0, 0.0]):
            pub.publish(Float64MultiArray(data=data))
        pub.publish(Float64MultiArray(data=[0.0, 300.0, 50.0]))
        values = wait_diag(col, '/almega_sim', 'rejected_commands', lambda x: int(x) >= 3)
        assert int(values['rejected_commands']) == 3, values
        values = wait_diag(col, '/almega_sim', 'commands_received', lambda x: int(x) >= 1)
        assert int(values['commands_received']) == 1
        assert proc.poll() is None
    finally:
        stop(proc)
        col.close()


def test_simulator_takes_watchdog_changes_at_run_time(tmp_path):
    """watchdog_timeout and watchdog_action change at run time and apply: after one command
    and none since, the watchdog trips after the new timeout with the new action. An invalid
    value, and a change of the plant's friction or of the run's duration, are refused with a
    reason naming the parameter."""
    domain = unique_domain()
    log = tmp_path / 'sim.log'
    col = Collector(domain, {'/diagnostics': DiagnosticArray, '/joint_states': JointState})
    pub = col.node.create_publisher(Float64MultiArray, '/effort_controller/commands', 100)
    proc = start(['-m', 'almega_fto_ros.nodes.sim_node'] + PARAMS +
                 ['-p', 'wait_subscribers:=1', '-p', 'rate_hz:=100.0'], ros_env(domain), log)
    try:
        end = time.monotonic() + 20
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < end, log.read_text()
            time.sleep(0.1)
        assert wait_running(col, '/almega_sim'), log.read_text()
        set_param = parameter_setter(col.node, '/almega_sim')
        for name, value in (('watchdog_timeout', 0.3), ('watchdog_action', 'hold')):
            result = set_param(name, value)
            assert result.successful, (name, result.reason)
        for name, value, reason in (
                ('watchdog_timeout', -1.0, 'watchdog_timeout out of range'),  # rclpy's range
                ('watchdog_action', 'brake', "one of ['zero', 'hold']"),
                ('friction.coulomb', [1.0, 1.0, 1.0], "'almega_sim.friction.coulomb' = [1.0, "
                 '1.0, 1.0]: expected unchanged at run time: it defines the run'),
                ('duration', 5.0, 'restart almega_sim')):
            result = set_param(name, value)
            assert not result.successful and reason in result.reason, (name, result.reason)
        assert wait_log(log, r'parameters changed: watchdog_action=hold', 10.0, proc), \
            log.read_text()
        pub.publish(Float64MultiArray(data=[0.0, 300.0, 50.0]))   # one command, then none
        assert wait_log(log, r'command watchdog: no command for 0\.3 s, applying hold', 20.0,
                        proc), log.read_text()
        assert proc.poll() is None
    finally:
        stop(proc)
        col.close()


def run_to_exit(args: List[str], log: Path, timeout: float = 30.0) -> Tuple[int, str]:
    """Start a node that should stop by itself (on its own domain); return its exit status and
    its log."""
    proc = start(args, ros_env(unique_domain()), log)
    try:
        code = proc.wait(timeout)
    finally:
        stop(proc)
    return code, log.read_text()


@pytest.mark.parametrize('name,value,expected', [
    ('alpha', 1.5, 'alpha <= 1'), ('K1', [200.0, -1.0, 200.0], '> 0'),
    ('observer', 'kalman', "one of ['gmo'"), ('K2', [1.0, 2.0], '3 numbers')])
def test_invalid_parameter_is_refused_at_start(tmp_path, name, value, expected):
    """An invalid parameter stops the node at start-up with exit status 2 and a message
    naming the parameter, the value and what was expected."""
    bad = tmp_path / 'bad.yaml'
    files = [ROOT / 'config' / 'almega_fto.yaml',
             ROOT / 'config' / 'scenarios' / 'paper_table1.yaml']
    values = node_params(files, 'fto_observer', {name: value})
    bad.write_text(yaml.safe_dump({'fto_observer': {'ros__parameters': values}}))
    code, log = run_to_exit(['-m', 'almega_fto_ros.nodes.observer_node', '--ros-args',
                             '--params-file', str(bad)], tmp_path / 'observer.log')
    assert code == 2, log
    assert name in log and str(value) in log and expected in log, log


def test_invalid_choice_of_a_node_parameter_is_refused_at_start(tmp_path):
    """A node-only parameter outside its choices (the simulator's ``mode`` given as
    ``lockstp``) stops the node at start-up as a schema parameter does: exit status 2 and a
    message naming the parameter, the value and the choices (not a silent real-time run)."""
    code, log = run_to_exit(['-m', 'almega_fto_ros.nodes.sim_node'] + PARAMS
                            + ['-p', 'mode:=lockstp'], tmp_path / 'sim.log')
    assert code == 2, log
    assert "parameter 'almega_sim.mode' = 'lockstp': expected one of ['realtime', " \
        "'lockstep']" in log, log


def test_run_time_change_outside_the_choices_is_refused():
    """A run-time change of a node-only string outside its choices (the simulator's
    ``watchdog_action``) is refused with the ParameterError message; a declared choice
    passes; a structural parameter and one that defines the run are refused, named."""
    from rclpy.parameter import Parameter
    from almega_fto_ros.errors import ParameterError
    from almega_fto_ros.nodes.parameters import check_runtime_change
    from almega_fto_ros.nodes.sim_node import RUNTIME_PARAMS
    with pytest.raises(ParameterError, match=r"parameter 'almega_sim.watchdog_action' = "
                       r"'brake': expected one of \['zero', 'hold'\]"):
        check_runtime_change([Parameter('watchdog_action', value='brake')], 'almega_sim',
                             RUNTIME_PARAMS)
    assert check_runtime_change([Parameter('watchdog_action', value='hold')], 'almega_sim',
                                RUNTIME_PARAMS) == {'watchdog_action': 'hold'}
    with pytest.raises(ParameterError, match='read-only'):
        check_runtime_change([Parameter('mode', value='lockstep')], 'almega_sim',
                             RUNTIME_PARAMS)
    with pytest.raises(ParameterError, match=r"'almega_sim.duration' = 5.0: expected "
                       'unchanged at run time'):
        check_runtime_change([Parameter('duration', value=5.0)], 'almega_sim', RUNTIME_PARAMS)


#: The stream of the run-time tests: 20 states of smooth motion and a varying torque.
STREAM_K = np.arange(20)
STREAM_Q = (0.1 + np.outer(1e-3 * STREAM_K, [1.0, 2.0, -1.0])
            + np.outer(1e-4 * STREAM_K ** 2, [1.0, -1.0, 2.0]))
STREAM_V = np.gradient(STREAM_Q, 1e-3, axis=0)
STREAM_TAU = np.array([10.0, 200.0, 40.0]) + np.outer(np.sin(0.3 * STREAM_K), [5.0, -3.0, 2.0])


def feed_stream(col, pub) -> np.ndarray:
    """Publish the stream to a fresh observer; return the estimates it sends back."""
    for i in STREAM_K:
        pub.publish(state(int(i), q=STREAM_Q[i], v=STREAM_V[i], effort=STREAM_TAU[i]))
    assert col.wait_for('/fto_observer/external_joint_torques', len(STREAM_K), 10.0)
    est = col.msgs['/fto_observer/external_joint_torques']
    assert [m.header.stamp.nanosec for m in est] == [int(i) * 1_000_000 for i in STREAM_K]
    return np.array([m.effort for m in est])


def offline_stream(overrides: dict) -> np.ndarray:
    """The estimates of an offline paper_table1 observer with ``overrides`` on the stream."""
    values = dict(load_scenario('paper_table1').values['fto_observer'], **overrides)
    ref = build_observer(values, build_model(values))
    ref.reset(STREAM_Q[0], STREAM_V[0])
    out = [ref.tau_d_hat.copy()]
    for i in STREAM_K[1:]:
        ref.update(STREAM_Q[i], STREAM_V[i], STREAM_TAU[i], 1e-3)
        out.append(ref.tau_d_hat.copy())
    return np.array(out)


def test_refused_atomic_request_changes_nothing_on_the_wire(observer):
    """Issue 33 on the wire: SetParametersAtomically {K1 = 300 (valid), contact threshold
    -1 (invalid)} is refused with a reason naming the threshold; the observer keeps reporting
    its K1 and estimates with it (an offline observer with the old gain, to 1e-9 N·m; the
    new gain's estimates differ by far more)."""
    from rcl_interfaces.srv import GetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter
    col, pub, proc = observer
    node = col.node
    atomic = node.create_client(SetParametersAtomically,
                                '/fto_observer/set_parameters_atomically')
    getter = node.create_client(GetParameters, '/fto_observer/get_parameters')
    assert atomic.wait_for_service(10.0) and getter.wait_for_service(10.0)
    result = call_service(atomic, SetParametersAtomically.Request(parameters=[
        Parameter('K1', value=[300.0] * 3).to_parameter_msg(),
        Parameter('collision.contact_threshold', value=-1.0).to_parameter_msg()])).result
    assert not result.successful
    assert "'collision.contact_threshold' = -1.0: expected every element > 0" in result.reason
    got = call_service(getter, GetParameters.Request(names=['K1'])).values[0]
    old_k1 = load_scenario('paper_table1').values['fto_observer']['K1']
    assert np.array_equal(np.broadcast_to(list(got.double_array_value) or got.double_value,
                                          (3,)), np.broadcast_to(old_k1, (3,)))
    old, new = offline_stream({}), offline_stream({'K1': [300.0] * 3})
    np.testing.assert_allclose(feed_stream(col, pub), old, atol=1e-9)
    assert np.abs(new - old).max() > 1e3 * 1e-9, np.abs(new - old).max()
    assert proc.poll() is None


def test_gains_change_at_run_time_and_bad_values_are_refused(observer):
    """Gains and thresholds change through the parameter services; an invalid value is
    refused with a reason and the old value stays; a structural parameter is read-only; the
    observer then estimates with the new gain (an offline observer with it, to 1e-9 N·m)."""
    from rcl_interfaces.srv import GetParameters
    col, pub, proc = observer
    node = col.node
    set_param = parameter_setter(node, '/fto_observer')
    getter = node.create_client(GetParameters, '/fto_observer/get_parameters')
    assert getter.wait_for_service(10.0)

    ok = set_param('K1', [300.0, 300.0, 300.0])
    assert ok.successful, ok.reason
    bad = set_param('K1', [300.0, -5.0, 300.0])
    assert not bad.successful and 'K1' in bad.reason and '-5.0' in bad.reason
    bad = set_param('collision.collision_threshold', 1.0)  # below the contact level 5 N·m
    assert not bad.successful and 'collision' in bad.reason
    ro = set_param('observer', 'gmo')
    assert not ro.successful
    got = call_service(getter, GetParameters.Request(names=['K1'])).values[0]
    assert list(got.double_array_value) == [300.0, 300.0, 300.0]
    # the observer uses the new gain: a stream fed now gives an offline observer's estimates
    # with K1 = 300 (and not those with the configured gain, which differ by far more)
    assert load_scenario('paper_table1').values['fto_observer']['K1'] != [300.0] * 3
    new, old = offline_stream({'K1': [300.0, 300.0, 300.0]}), offline_stream({})
    np.testing.assert_allclose(feed_stream(col, pub), new, atol=1e-9)
    assert np.abs(new - old).max() > 1e3 * 1e-9, np.abs(new - old).max()
    assert proc.poll() is None
