"""The payload at run time through ROS: ``payload.*`` on fto_observer and effort_controller.

In process (each node in the test process, requests through its parameter services, as
``test_parameters_in_process.py``): ``payload.mass`` set alone (what ``ros2 param set
/fto_observer payload.mass 2.0`` sends) and mass with centre of mass in one
``SetParametersAtomically`` take effect from the next state: the node's estimates equal an
offline observer told of the payload after the same state, and the controller's commands an
offline controller's; a bad value is refused by name and nothing of the request is applied.

In real time (``bringup``, 250 Hz): the simulated arm holds a 2 kg part the observer was not
told of; the part's weight shows as a disturbance until the payload is set while the system
runs, then the estimate returns to zero, the detector switched on then stays clear, and a
refused request (a bad inertia with a new mass) changes nothing (the mass it carried would
flag).
"""

import time

import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from almega_fto_ros.core.dynamics.payload import Payload
from almega_fto_ros.core.scenario import build_model, build_observer, load_scenario

from rostest import Collector, ros_env, start_paused_bringup, stop, unique_domain
from test_parameters_in_process import (K, Q, TAU, V, commands, cdr_state, offline_commands,
                                        reported, ros, set_atomically, set_each)

__all__ = ['ros']      # the fixture, imported for the tests below

COM = [0.03, -0.02, 0.08]
#: A body whose principal moments break the triangle inequality (0.3 > 0.1 + 0.1).
BAD_INERTIA = [0.1, 0.1, 0.3, 0.0, 0.0, 0.0]


def feed(node, ks) -> list:
    """Feed states ``ks`` of the test stream to the observer node; return its estimates."""
    got = []
    node.publish = lambda ns, q, tau_hat: got.append(np.array(tau_hat))
    for k in ks:
        node.on_state(cdr_state(k))
    return got


def offline(changes: dict) -> np.ndarray:
    """The estimates of an offline observer (paper_table1) told ``changes[k]`` after state k
    (before state k + 1), as the node applies a parameter change between two states."""
    values = load_scenario('paper_table1').values['fto_observer']
    ref = build_observer(values, build_model(values))
    ref.reset(Q[0], V[0])
    out = [ref.tau_d_hat.copy()]
    for k in K[1:]:
        if k - 1 in changes:
            ref.set_payload(changes[k - 1])
        out.append(ref.update(Q[k], V[k], TAU[k], 1e-3))
    return np.array(out)


def test_observer_payload_from_the_next_state(ros):
    """``payload.mass`` alone, then mass and centre of mass atomically: each from the next
    state (the estimates equal an offline observer's told after the same state, to 1e-9 N·m,
    and differ from one never told); a bad request changes nothing."""
    from almega_fto_ros.nodes.observer_node import FtoObserver
    node = FtoObserver(context=ros[0])
    try:
        node.on_reset(None, type('Response', (), {})())
        got = feed(node, K[:8])
        ok = set_each(ros, node, payload__mass=2.0)[0]          # ros2 param set
        assert ok.successful, ok.reason
        assert node.model.payload == Payload.from_values(2.0)
        got += feed(node, K[8:14])
        ok = set_atomically(ros, node, payload__mass=1.5, payload__com=COM)
        assert ok.successful, ok.reason
        got += feed(node, K[14:])
        told = {7: Payload.from_values(2.0), 13: Payload.from_values(1.5, COM)}
        np.testing.assert_allclose(np.array(got), offline(told), atol=1e-9)
        assert np.abs(offline({}) - offline(told)).max() > 1e-3
        assert reported(ros, node, ['payload.mass', 'payload.com']) == {
            'payload.mass': 1.5, 'payload.com': COM}
        # refused, by name, with nothing of the request applied
        before = node.model.payload
        bad = set_atomically(ros, node, payload__mass=3.0, payload__inertia=BAD_INERTIA)
        assert not bad.successful
        assert "'fto_observer.payload.inertia' = [0.1, 0.1, 0.3, 0.0, 0.0, 0.0]" in bad.reason
        assert 'triangle' in bad.reason, bad.reason
        bad = set_each(ros, node, payload__mass=-1.0)[0]
        assert not bad.successful and 'payload.mass' in bad.reason and '-1.0' in bad.reason
        assert node.model.payload == before
        assert reported(ros, node, ['payload.mass', 'payload.inertia']) == {
            'payload.mass': 1.5, 'payload.inertia': [0.0] * 6}
    finally:
        node.destroy_node()


def test_controller_payload_in_its_model_terms(ros):
    """effort_controller: the payload set at run time is in its model terms (gravity and
    feedforward) from the next state: its commands equal an offline controller's whose model
    carries it (and differ by the part's weight from the ones without)."""
    from almega_fto_ros.nodes.controller_node import EffortController
    node = EffortController(context=ros[0])
    try:
        ok = set_atomically(ros, node, payload__mass=2.0, payload__com=COM)
        assert ok.successful, ok.reason
        values = load_scenario('paper_table1').values['effort_controller']
        with_part = dict(values, **{'payload.mass': 2.0, 'payload.com': COM})
        got = commands(node)
        np.testing.assert_allclose(got, offline_commands(with_part), atol=1e-9)
        assert np.abs(got - offline_commands(values)).max() > 5.0
        bad = set_atomically(ros, node, payload__mass=1.0, payload__inertia=BAD_INERTIA)
        assert not bad.successful and 'effort_controller.payload.inertia' in bad.reason
        assert node.model.payload == Payload.from_values(2.0, COM)
    finally:
        node.destroy_node()


def _service(col, srv_type, name, request, timeout=10.0):
    """Call a service of the running system from the collector's node."""
    client = col.node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), name
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.005)
        assert future.done(), f'no answer from {name}'
        return future.result()
    finally:
        col.node.destroy_client(client)


def _set(col, atomic: bool, **values):
    request_type = SetParametersAtomically if atomic else SetParameters
    request = request_type.Request(parameters=[
        Parameter(k.replace('__', '.'), value=v).to_parameter_msg() for k, v in values.items()])
    name = '/fto_observer/set_parameters' + ('_atomically' if atomic else '')
    response = _service(col, request_type, name, request)
    return response.result if atomic else response.results[0]


ESTIMATES = '/fto_observer/external_joint_torques'
#: The untold part is read from the estimates stamped this late or later [s]: the observer
#: starts from zero at t = 0 and has converged well before.
UNTOLD_AFTER = 0.5


def next_estimates(col, skip: int, count: int, timeout: float = 60.0) -> np.ndarray:
    """Wait for ``skip + count`` estimates more than ``col`` holds now; return the last ``count``
    of them (count, n) [N·m]. Counted, not timed: under load the rate drops (40 % of 250 Hz is
    the soak's loaded bound), and a window of wall time then holds too few (CI36, 2026-12-25:
    42 estimates in 0.4 s where 50 were asked for). The ``skip`` are the observer's transient
    after a change, and the estimates already in flight."""
    with col.lock:
        first = len(col.msgs[ESTIMATES]) + skip
    assert col.wait_for(ESTIMATES, first + count, timeout), (first, count)
    with col.lock:
        return np.array([list(m.effort) for m in col.msgs[ESTIMATES][first:first + count]])


def stamp_s(msg) -> float:
    """The header stamp of ``msg`` [s]."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


@pytest.mark.realtime
def test_realtime_payload_set_while_running(tmp_path):
    """bringup in real time, the arm holding a 2 kg part the observer is not told of (its
    detector off): the part reads as 5-10 N·m on joint 2; ``payload.mass 2.0`` alone takes
    most of it away, mass and centre of mass atomically the rest (below 1 N·m); the detector
    switched on stays clear; a refused request (a new mass with a bad inertia) changes
    nothing: no flag, the mass reported as before."""
    domain = unique_domain()
    col = Collector(domain, {'/joint_states': JointState, '/fto_observer/collision': Bool,
                             ESTIMATES: JointState})
    args = ['--scenario', 'paper_table1', '--set', "almega_sim.disturbances=['']",
            '--set', 'almega_sim.duration=0.0',
            # a controller stalled by the load holds its last command: the watchdog's zero
            # torque drops the arm, and the sampled observer's transient of that fall
            # flagged a collision (CI39, 2026-12-25: 0.24 s of zero torque at the start)
            '--set', 'almega_sim.watchdog_action=hold',
            '--set', 'almega_sim.plant.part.mass=2.0',
            '--set', f'almega_sim.plant.part.com={COM}',
            '--set', 'almega_sim.plant.part.times=[0.0]',
            '--set', 'fto_observer.collision.contact_threshold=0.0',
            '--set', 'fto_observer.collision.collision_threshold=0.0']
    proc = start_paused_bringup(col, args, ros_env(domain), tmp_path / 'bringup.log')
    try:
        assert col.wait_for(ESTIMATES, 250, 60.0)
        with col.lock:
            assert stamp_s(col.msgs[ESTIMATES][-1]) >= UNTOLD_AFTER
        untold = next_estimates(col, 0, 100)
        assert np.abs(untold[:, 1]).min() > 3.0, np.abs(untold[:, 1]).min()
        ok = _set(col, False, payload__mass=2.0)
        assert ok.successful, ok.reason
        mass_only = next_estimates(col, 100, 50)     # 0.4-0.6 s after the change at 250 Hz
        ok = _set(col, True, payload__mass=2.0, payload__com=COM)
        assert ok.successful, ok.reason
        told = next_estimates(col, 100, 50)
        assert np.abs(mass_only[:, 1]).max() < 0.5 * np.abs(untold[:, 1]).min()
        assert np.abs(told).max() < 1.0, np.abs(told).max(axis=0)
        ok = _set(col, True, collision__contact_threshold=[4.14, 3.6, 1.58],
                  collision__collision_threshold=[6.21, 5.41, 2.38])
        assert ok.successful, ok.reason
        bad = _set(col, True, payload__mass=3.0, payload__inertia=BAD_INERTIA)
        assert not bad.successful and 'fto_observer.payload.inertia' in bad.reason
        after = next_estimates(col, 0, 375)          # 1.5 s at 250 Hz
        answer = _service(col, GetParameters, '/fto_observer/get_parameters',
                          GetParameters.Request(names=['payload.mass']))
        assert parameter_value_to_python(answer.values[0]) == 2.0
        assert np.abs(after).max() < 1.0, np.abs(after).max(axis=0)
        with col.lock:
            flags = [m.data for m in col.msgs['/fto_observer/collision']]
        assert flags and not any(flags), 'a collision flagged'
    finally:
        stop(proc)
        col.close()
