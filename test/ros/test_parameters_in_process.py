"""Run-time parameter changes, all or nothing, in every node (in-process node tests).

Each node is built in the test process with its own rclpy Context (own domain, localhost
discovery); requests go through its parameter services from a client node of the same
context (SetParametersAtomically, SetParameters) or through ``Node.set_parameters*`` (the
calls those services make). A refused atomic request (a valid value and an invalid one of
another parameter) changes nothing: the values reported and the node's behaviour stay (the
observer's next estimates equal an offline observer's with the old gains). In a non-atomic
call each parameter succeeds or fails alone, and the values reported are the ones the node
computes with.
"""

import numpy as np
import pytest
import rclpy
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from almega_fto_ros.core.scenario import (build_model, build_observer,
                                          build_reactive_controller, load_scenario)

from rostest import ROOT, unique_domain

NS = 1_000_000_000
PARAMS = ['--ros-args', '--params-file', str(ROOT / 'config' / 'almega_fto.yaml'),
          '--params-file', str(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml')]
#: 20 states of a 1 kHz stream: smooth motion, a varying torque [rad, rad/s, N·m]
K = np.arange(20)
Q = 0.1 + np.outer(1e-3 * K, [1.0, 2.0, -1.0]) + np.outer(1e-4 * K ** 2, [1.0, -1.0, 2.0])
V = np.gradient(Q, 1e-3, axis=0)
TAU = np.array([10.0, 200.0, 40.0]) + np.outer(np.sin(0.3 * K), [5.0, -3.0, 2.0])


@pytest.fixture
def ros(monkeypatch):
    """A Context of the test's own (own domain, localhost discovery), an executor on it and a
    client node; yields ``(context, executor, client)``; everything destroyed after."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(args=PARAMS, context=context, domain_id=unique_domain(),
               signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=context)
    client = Node('parameter_client', context=context, use_global_arguments=False)
    executor.add_node(client)
    try:
        yield context, executor, client
    finally:
        executor.shutdown()
        client.destroy_node()
        rclpy.shutdown(context=context)


def call(ros, node: Node, srv_type, name: str, request):
    """Call the node's parameter service ``name`` from the client node, spinning both."""
    _, executor, client = ros
    executor.add_node(node)
    try:
        cli = client.create_client(srv_type, f'{node.get_fully_qualified_name()}/{name}')
        assert cli.wait_for_service(10.0), name
        future = cli.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), f'no answer from {name}'
        client.destroy_client(cli)
        return future.result()
    finally:
        executor.remove_node(node)


def set_atomically(ros, node, **values):
    """One SetParametersAtomically call; return its result."""
    request = SetParametersAtomically.Request(parameters=[
        Parameter(name.replace('__', '.'), value=v).to_parameter_msg()
        for name, v in values.items()])
    return call(ros, node, SetParametersAtomically, 'set_parameters_atomically',
                request).result


def set_each(ros, node, **values):
    """One (non-atomic) SetParameters call; return its results, one per parameter."""
    request = SetParameters.Request(parameters=[
        Parameter(name.replace('__', '.'), value=v).to_parameter_msg()
        for name, v in values.items()])
    return call(ros, node, SetParameters, 'set_parameters', request).results


def reported(ros, node, names) -> dict:
    """Return the values the node reports (GetParameters), as Python values."""
    answer = call(ros, node, GetParameters, 'get_parameters',
                  GetParameters.Request(names=list(names)))
    return {name: _plain(parameter_value_to_python(v))
            for name, v in zip(names, answer.values)}


def _plain(value):
    return list(value) if not isinstance(value, (str, bool, int, float)) else value


def same(a, b) -> bool:
    """Whether two parameter values are equal (a number broadcast as a per-joint list)."""
    if isinstance(a, (list, tuple, np.ndarray)) or isinstance(b, (list, tuple, np.ndarray)):
        return bool(np.array_equal(*np.broadcast_arrays(np.asarray(a, dtype=float),
                                                        np.asarray(b, dtype=float))))
    return a == b


def assert_reported_is_used(ros, node) -> None:
    """Every run-time parameter the node reports equals the value it computes with."""
    names = sorted(node.runtime.changeable)
    got = reported(ros, node, names)
    for name in names:
        assert same(got[name], node.p[name]), (name, got[name], node.p[name])


def cdr_state(k: int) -> bytes:
    """The CDR bytes of state ``k`` of the test stream."""
    msg = JointState(name=['joint_1', 'joint_2', 'joint_3'], position=Q[k].tolist(),
                     velocity=V[k].tolist(), effort=TAU[k].tolist())
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(k) * 1_000_000, NS)
    return serialize_message(msg)


def estimates(observer_node) -> np.ndarray:
    """Feed the test stream to the observer node (its subscription callback) from a reset;
    return the estimates it publishes."""
    got = []
    observer_node.publish = lambda ns, q, tau_hat: got.append(np.array(tau_hat))
    observer_node.on_reset(None, type('Response', (), {})())
    for k in K:
        observer_node.on_state(cdr_state(k))
    return np.array(got)


def offline_estimates(values: dict) -> np.ndarray:
    """The estimates of an offline observer with ``values`` (fto_observer parameters)."""
    ref = build_observer(values, build_model(values))
    ref.reset(Q[0], V[0])
    out = [ref.tau_d_hat.copy()]
    for k in K[1:]:
        ref.update(Q[k], V[k], TAU[k], 1e-3)
        out.append(ref.tau_d_hat.copy())
    return np.array(out)


def observer_values(form: str) -> dict:
    """The observer's parameters of the test (paper_table1, observer ``form``)."""
    return dict(load_scenario('paper_table1').values['fto_observer'], observer=form)


#: Per observer form: its gain and a valid new value (far from the configured one).
GAINS = {'gmo': ('K0', 2000.0), 'fto_momentum': ('K1', 300.0)}


@pytest.mark.parametrize('form', sorted(GAINS))
def test_observer_refused_atomic_request_changes_nothing(ros, form):
    """The issue's case: SetParametersAtomically {gain (valid), contact threshold -1} is
    refused with a reason naming the threshold, its value and the rule; every value stays,
    and the next estimates equal an offline observer's with the old gain (to 1e-9 N·m),
    which those with the new gain are not."""
    from almega_fto_ros.nodes.observer_node import FtoObserver
    node = FtoObserver(context=ros[0], parameter_overrides=[Parameter('observer', value=form)])
    try:
        gain, new = GAINS[form]
        names = sorted(node.runtime.changeable)
        before = reported(ros, node, names)
        result = set_atomically(ros, node, **{gain: [new] * 3,
                                              'collision__contact_threshold': -1.0})
        assert not result.successful
        assert "'collision.contact_threshold' = -1.0: expected" in result.reason, result.reason
        assert reported(ros, node, names) == before
        assert_reported_is_used(ros, node)
        values = observer_values(form)
        got, old = estimates(node), offline_estimates(values)
        assert len(got) == len(K)
        np.testing.assert_allclose(got, old, atol=1e-9)
        np.testing.assert_array_equal(node.observer.gains[gain], values[gain])
        with_new = offline_estimates(dict(values, **{gain: [new] * 3}))
        assert np.abs(with_new - old).max() > 1e-6, np.abs(with_new - old).max()
    finally:
        node.destroy_node()


def test_observer_non_atomic_request_each_alone(ros):
    """SetParameters with valid and invalid values: each succeeds or fails alone (the gain,
    the gap rule and the damping change; the invalid threshold and the model's friction do
    not); what the node reports is what it computes with (the observer's gains, the
    detector's thresholds, the stream's gap rule, the wrench damping); its next estimates
    equal an offline observer's with the new gain."""
    from almega_fto_ros.nodes.observer_node import FtoObserver
    node = FtoObserver(context=ros[0])
    try:
        before = reported(ros, node, ['collision.contact_threshold', 'friction.coulomb'])
        results = set_each(ros, node, K1=[300.0] * 3, collision__contact_threshold=-1.0,
                           max_gap=0.02, friction__coulomb=[1.0, 1.0, 1.0],
                           wrench__damping=0.1)
        assert [r.successful for r in results] == [True, False, True, False, True], \
            [r.reason for r in results]
        assert "'collision.contact_threshold' = -1.0" in results[1].reason
        assert "'fto_observer.friction.coulomb' = [1.0, 1.0, 1.0]: expected unchanged at " \
            'run time' in results[3].reason, results[3].reason
        got = reported(ros, node, ['K1', 'collision.contact_threshold', 'max_gap',
                                   'friction.coulomb', 'wrench.damping'])
        assert got['K1'] == [300.0] * 3 and got['max_gap'] == 0.02
        assert got['wrench.damping'] == 0.1
        assert got['collision.contact_threshold'] == before['collision.contact_threshold']
        assert got['friction.coulomb'] == before['friction.coulomb']
        assert_reported_is_used(ros, node)
        np.testing.assert_array_equal(node.observer.gains['K1'], got['K1'])
        assert same(node.detector.contact_threshold, got['collision.contact_threshold'])
        assert node.stream.max_gap == 0.02 and node.wrench.damping == 0.1
        np.testing.assert_array_equal(node.model.friction.coulomb, got['friction.coulomb'])
        np.testing.assert_allclose(
            estimates(node),
            offline_estimates(dict(observer_values('fto_momentum'), K1=[300.0] * 3)),
            atol=1e-9)
    finally:
        node.destroy_node()


def test_observer_thresholds_validated_as_at_start(ros):
    """Thresholds change as a set, validated as at start: both levels 0 turn the detector off
    (it was on), both given turn it on again; a collision level below the contact level is
    refused with the pair's rule and changes nothing."""
    from almega_fto_ros.nodes.observer_node import FtoObserver
    node = FtoObserver(context=ros[0])
    try:
        assert node.detecting
        ok = set_atomically(ros, node, collision__contact_threshold=0.0,
                            collision__collision_threshold=0.0)
        assert ok.successful, ok.reason
        assert not node.detecting
        ok = set_atomically(ros, node, collision__contact_threshold=[4.0, 5.0, 6.0],
                            collision__collision_threshold=[8.0, 9.0, 10.0])
        assert ok.successful, ok.reason
        assert node.detecting
        np.testing.assert_array_equal(node.detector.contact_threshold, [4.0, 5.0, 6.0])
        bad = set_each(ros, node, collision__collision_threshold=1.0)[0]
        assert not bad.successful and 'collision.collision_threshold' in bad.reason
        assert 'every element >= contact_threshold' in bad.reason, bad.reason
        np.testing.assert_array_equal(node.detector.collision_threshold, [8.0, 9.0, 10.0])
        assert_reported_is_used(ros, node)
    finally:
        node.destroy_node()


class Commands:
    """Stands in for the controller's command publisher: keeps the commands it gets."""

    def __init__(self) -> None:
        self.data = []

    def publish(self, raw: bytes) -> None:
        self.data.append(list(deserialize_message(raw, Float64MultiArray).data))


def commands(controller_node) -> np.ndarray:
    """Feed the test stream to the controller node; return the commands it publishes."""
    controller_node.pub = Commands()
    for k in K:
        controller_node.on_state(cdr_state(k))
    return np.array(controller_node.pub.data)


def offline_commands(values: dict) -> np.ndarray:
    """The commands of an offline controller with ``values`` (effort_controller parameters)."""
    ctrl = build_reactive_controller(values, build_model(values))
    return np.array([ctrl.cycle(k * 1e-3, Q[k], V[k], 1e-3 if k else 0.0, None) for k in K])


def test_controller_refused_atomic_request_changes_nothing(ros):
    """{feedforward false (valid), kd -1 (invalid)} atomically: refused with a reason naming
    kd, nothing changes and the commands equal an offline controller's with the old values;
    non-atomic, each alone, and the values reported are the ones the controller computes with
    (compensation_timeout too; the model's friction is refused)."""
    from almega_fto_ros.nodes.controller_node import EffortController
    node = EffortController(context=ros[0])
    try:
        names = sorted(node.runtime.changeable)
        before = reported(ros, node, names)
        result = set_atomically(ros, node, feedforward=False, kd=[-1.0, 1.0, 1.0])
        assert not result.successful and 'kd' in result.reason and '-1.0' in result.reason
        assert reported(ros, node, names) == before
        assert node.tracking.feedforward
        values = load_scenario('paper_table1').values['effort_controller']
        np.testing.assert_allclose(commands(node), offline_commands(values), atol=1e-9)
        results = set_each(ros, node, kp=[5000.0] * 3, kd=[-1.0, 1.0, 1.0],
                           compensation_timeout=0.2, friction__coulomb=[1.0, 1.0, 1.0],
                           feedforward=False)
        assert [r.successful for r in results] == [True, False, True, False, True], \
            [r.reason for r in results]
        assert_reported_is_used(ros, node)
        got = reported(ros, node, ['kp', 'kd', 'compensation_timeout', 'feedforward'])
        np.testing.assert_array_equal(node.tracking.kp, got['kp'])
        np.testing.assert_array_equal(node.tracking.kd, got['kd'])
        assert node.p['compensation_timeout'] == got['compensation_timeout'] == 0.2
        assert node.tracking.feedforward is got['feedforward'] is False
        node.ctrl.reset()
        node.last_ns = None
        np.testing.assert_allclose(
            commands(node), offline_commands(dict(values, kp=[5000.0] * 3, feedforward=False)),
            atol=1e-9)
    finally:
        node.destroy_node()


def test_simulator_refused_atomic_request_changes_nothing(ros):
    """{watchdog_timeout 0.3 (valid), watchdog_action 'brake' (invalid)} atomically: refused,
    nothing changes (the watchdog's step count neither); non-atomic, each alone (duration and
    the plant's friction are refused), and the watchdog runs with what is reported."""
    from almega_fto_ros.nodes.sim_node import AlmegaSim, watchdog_steps
    node = AlmegaSim(context=ros[0])
    try:
        names = sorted(node.runtime.changeable)
        before, steps = reported(ros, node, names), node.watchdog_steps
        result = set_atomically(ros, node, watchdog_timeout=0.3, watchdog_action='brake')
        assert not result.successful
        assert "'almega_sim.watchdog_action' = 'brake': expected one of" in result.reason
        assert reported(ros, node, names) == before and node.watchdog_steps == steps
        results = set_each(ros, node, watchdog_timeout=0.3, duration=5.0,
                           watchdog_action='hold', friction__coulomb=[1.0, 1.0, 1.0])
        assert [r.successful for r in results] == [True, False, True, False], \
            [r.reason for r in results]
        assert 'restart almega_sim' in results[1].reason
        assert_reported_is_used(ros, node)
        assert node.p['watchdog_action'] == 'hold' and node.p['watchdog_timeout'] == 0.3
        assert node.watchdog_steps == watchdog_steps(node.p) != steps
        assert reported(ros, node, ['duration'])['duration'] == node.p['duration'] != 5.0
    finally:
        node.destroy_node()


def test_recorder_keeps_its_time_base(ros, tmp_path):
    """The recorder's parameters are structural; use_sim_time is refused at run time (the
    bag's log times keep their time base): an atomic request with it and a structural
    parameter changes nothing, and alone it is refused with a reason; the clock stays."""
    from almega_fto_ros.nodes.recorder_node import McapRecorder
    node = McapRecorder(context=ros[0], parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'run.mcap'))])
    try:
        result = set_atomically(ros, node, use_sim_time=True, qos_depth=5)
        assert not result.successful
        results = set_each(ros, node, use_sim_time=True, qos_depth=5)
        assert [r.successful for r in results] == [False, False]
        assert "'mcap_recorder.use_sim_time' = True: expected unchanged while recording" \
            in results[0].reason, results[0].reason
        assert reported(ros, node, ['use_sim_time', 'qos_depth']) == {
            'use_sim_time': False, 'qos_depth': 1000}
        assert not node.get_clock().ros_time_is_active
    finally:
        node.finish()
        node.destroy_node()


def test_live_view_changes_nothing_it_was_refused(ros):
    """The live view's parameters are structural: an atomic request with use_sim_time and a
    structural one changes nothing; non-atomic, use_sim_time alone changes the node's clock
    (what it reports is what it uses) and the structural one is refused."""
    from almega_fto_ros.nodes.live_node import LiveNode
    node = LiveNode(context=ros[0], parameter_overrides=[Parameter('port', value=0)])
    try:
        result = set_atomically(ros, node, use_sim_time=True, backlog=5)
        assert not result.successful
        assert not node.get_clock().ros_time_is_active
        results = set_each(ros, node, use_sim_time=True, backlog=5)
        assert [r.successful for r in results] == [True, False]
        got = reported(ros, node, ['use_sim_time', 'backlog'])
        assert got['use_sim_time'] is True and got['backlog'] != 5
        assert node.get_clock().ros_time_is_active
    finally:
        node.close()
        node.destroy_node()


def test_simulator_takes_an_empty_disturbance_list(ros):
    """``-p disturbances:=[]`` (ROS gives an empty list no type: it is declared unset) starts
    the simulator with no disturbance; it crashed with a TypeError in ``declare_schema``."""
    from almega_fto_ros.nodes.sim_node import AlmegaSim
    node = AlmegaSim(context=ros[0], cli_args=['--ros-args', '-p', 'disturbances:=[]'])
    try:
        assert node.p['disturbances'] == []
        assert not any(k.startswith('disturbance.') for k in node.p)
    finally:
        node.destroy_node()
