"""``~/estimate_payload`` (std_srvs/Trigger) on fto_observer, called through its ROS service.

In process (the node in the test process with its own Context, the service called from a
client node, as ``test_parameters_in_process.py``): the states are those of a simulated
Almega 3-axis (``paper_table1``) holding a 2 kg part (test/payload_runs.py), fed to the
node's subscription callback. Refused before any state, and while the arm moves, with the
reason; at rest, with the part declared roughly (its mass, no centre of mass), the estimate
is applied as ``payload.*`` (reported by GetParameters), takes effect from the next state
(the estimate drops) and raises no flag with the detector on; with ``payload.estimate_apply``
false it is only reported.

In real time (``bringup``, 250 Hz): the arm resting with the part, its mass declared, the
detector on: the service's estimate applies while the system runs, the estimate drops from
0.78 N·m to zero and nothing is flagged.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from almega_fto_ros.core import params as P
from almega_fto_ros.core.scenario import load_scenario

from test_parameters_in_process import call, reported, ros, set_atomically

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from payload_runs import arm_model, PART, RestPoses, run  # noqa: E402

__all__ = ['ros']      # the fixture, imported for the tests below

NS = 1_000_000_000
POSES = [[0.3, -0.4, 0.8], [-0.3, 0.5, -0.3]]


def _states():
    """(t, q, v, effort) of the arm holding the part: 2.5 s at POSES[0], 1 s move, 3.5 s rest
    (the scenario's disturbance left out)."""
    values = load_scenario('paper_table1').values[P.SIM]
    ref = RestPoses(POSES, hold=2.5, move=1.0)
    return run('paper_table1', ref, 7.0, arm_model(values))


def _feed(node, states, lo, hi, got):
    """Feed the states with lo <= t < hi to the node; append its estimates to ``got``."""
    t, q, v, effort = states
    node.publish = lambda ns, q_, tau_hat: got.append(np.array(tau_hat))
    for k in np.flatnonzero((t >= lo) & (t < hi)):
        msg = JointState(name=['joint_1', 'joint_2', 'joint_3'], position=q[k].tolist(),
                         velocity=v[k].tolist(), effort=effort[k].tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(t[k] * NS)), NS)
        node.on_state(serialize_message(msg))


def _estimate(ros, node):
    return call(ros, node, Trigger, 'estimate_payload', Trigger.Request())


def test_estimate_payload_service(ros):
    from almega_fto_ros.nodes.observer_node import FtoObserver
    states = _states()
    node = FtoObserver(context=ros[0])
    try:
        answer = _estimate(ros, node)
        assert not answer.success and 'no state received yet' in answer.message
        # the detector off until the part is declared; the package's default alpha = 1 (the
        # paper's 0.7 still creeps by 0.8 N·m a second after the start here)
        ok = set_atomically(ros, node, collision__contact_threshold=[0.0] * 3,
                            collision__collision_threshold=[0.0] * 3, alpha=1.0)
        assert ok.successful, ok.reason
        got = []
        _feed(node, states, 0.0, 0.5, got)
        # the cell program declares the part's mass at the pick (its centre of mass unknown)
        ok = set_atomically(ros, node, payload__mass=2.0)
        assert ok.successful, ok.reason
        answer = _estimate(ros, node)           # the declaration started a new window
        assert not answer.success and 'payload.estimate_window = 1 s needed' in answer.message
        _feed(node, states, 0.5, 1.0, got)
        ok = set_atomically(ros, node, collision__contact_threshold=[8.0, 8.0, 4.0],
                            collision__collision_threshold=[12.0, 12.0, 6.0])
        assert ok.successful, ok.reason
        _feed(node, states, 1.0, 2.0, got)
        before = np.abs(np.array(got[-200:])).max(axis=0)
        answer = _estimate(ros, node)
        assert answer.success, answer.message
        assert 'applied as payload.* from the next state' in answer.message
        assert 'mass 2' in answer.message and '±' in answer.message
        assert 'com determined only along' in answer.message    # one pose of a 3-axis arm
        values = reported(ros, node, ['payload.mass', 'payload.com'])
        assert abs(values['payload.mass'] - 2.0) <= 0.05 * 2.0
        assert node.model.payload.mass == values['payload.mass']
        mark = len(got)
        _feed(node, states, 2.0, 2.4, got)            # still at rest
        after = np.abs(np.array(got[mark + 150:])).max(axis=0)
        print(f'\nestimate_payload: {answer.message}\n  |tau_hat| before {before.round(3)}, '
              f'after {after.round(3)} N·m')
        assert after.max() < 0.1 * before.max(), (before, after)
        assert not node.state.collision and not node.state.contact
        # while the arm moves: refused, nothing applied
        _feed(node, states, 2.4, 3.6, got)
        answer = _estimate(ros, node)
        assert not answer.success and 'the arm moves' in answer.message, answer.message
        assert reported(ros, node, ['payload.mass']) == {'payload.mass': values['payload.mass']}
        # the second orientation completes the com (but along the joint axes, y)
        _feed(node, states, 3.6, 6.0, got)
        answer = _estimate(ros, node)
        assert answer.success and '2 pose(s)' in answer.message, answer.message
        values = reported(ros, node, ['payload.mass', 'payload.com'])
        print(f'  then {answer.message}')
        assert abs(values['payload.mass'] - 2.0) <= 0.05 * 2.0
        assert abs(values['payload.com'][0] - PART['com'][0]) <= 0.01
        assert abs(values['payload.com'][2] - PART['com'][2]) <= 0.01
        # payload.estimate_apply false: reported only
        ok = set_atomically(ros, node, payload__estimate_apply=False)
        assert ok.successful, ok.reason
        _feed(node, states, 6.0, 7.0, got)        # a window with the payload just applied
        answer = _estimate(ros, node)
        assert answer.success and 'not applied (payload.estimate_apply is false)' in \
            answer.message, answer.message
        assert reported(ros, node, ['payload.mass', 'payload.com']) == values
        assert not node.state.collision
    finally:
        node.destroy_node()


@pytest.mark.realtime
def test_realtime_estimate_payload_while_running(tmp_path):
    """bringup in real time (250 Hz), the arm resting at a pose holding a 2 kg part whose
    mass the cell program declared (its centre of mass not: the part reads as 0.78 N·m); the
    detector on; ``~/estimate_payload`` answers with the values, applies them (GetParameters
    reports them), the estimate drops below 0.3 N·m from then on and no collision is flagged
    at any time."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    from std_msgs.msg import Bool

    from rostest import Collector, ros_env, start_paused_bringup, stop, unique_domain
    from test_payload_ros import _service, ESTIMATES, next_estimates

    domain = unique_domain()
    col = Collector(domain, {'/joint_states': JointState, '/fto_observer/collision': Bool,
                             ESTIMATES: JointState})
    pose = '[0.3, -0.4, 0.8]'
    args = ['--scenario', 'paper_table1', '--set', "almega_sim.disturbances=['']",
            '--set', 'almega_sim.duration=0.0',
            # a controller stalled by the load holds its last command: the watchdog's zero
            # torque drops the arm, and the sampled observer's transient of that fall
            # flagged a collision (CI39, 2026-12-25: 0.24 s of zero torque at the start)
            '--set', 'almega_sim.watchdog_action=hold',
            '--set', f'almega_sim.initial_position={pose}',
            '--set', 'almega_sim.initial_velocity=0.0',
            '--set', 'effort_controller.reference.amplitude=0.0',
            '--set', f'effort_controller.reference.offset={pose}',
            '--set', 'almega_sim.plant.part.mass=2.0',
            '--set', f"almega_sim.plant.part.com={list(PART['com'])}",
            '--set', 'almega_sim.plant.part.times=[0.0]',
            '--set', 'fto_observer.payload.mass=2.0',
            '--set', 'fto_observer.alpha=1.0',
            '--set', 'fto_observer.collision.contact_threshold=[8.0, 8.0, 4.0]',
            '--set', 'fto_observer.collision.collision_threshold=[12.0, 12.0, 6.0]']
    proc = start_paused_bringup(col, args, ros_env(domain), tmp_path / 'bringup.log')
    try:
        assert col.wait_for(ESTIMATES, 500, 60.0)       # 2 s of states
        untold = next_estimates(col, 0, 100)
        answer = col.trigger('/fto_observer/estimate_payload')
        assert answer is not None and answer.success, answer
        assert 'applied as payload.* from the next state' in answer.message
        got = _service(col, GetParameters, '/fto_observer/get_parameters',
                       GetParameters.Request(names=['payload.mass', 'payload.com']))
        mass, com = (parameter_value_to_python(v) for v in got.values)
        assert abs(mass - 2.0) <= 0.1 and list(com) != [0.0, 0.0, 0.0], (mass, com)
        after = next_estimates(col, 75, 175)      # 0.3-1.0 s after the answer at 250 Hz
        print(f'\nreal time: {answer.message}\n  |tau_hat| before '
              f'{np.abs(untold).max(axis=0).round(3)}, after {np.abs(after).max(axis=0).round(3)}')
        assert np.abs(after).max() < 0.3, np.abs(after).max(axis=0)
        assert np.abs(untold).max() > 2 * np.abs(after).max()
        with col.lock:
            flags = [m.data for m in col.msgs['/fto_observer/collision']]
        assert flags and not any(flags), 'a collision flagged'
    finally:
        stop(proc)
        col.close()
