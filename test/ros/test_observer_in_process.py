"""``fto_observer`` built in the test process and driven through its callbacks (issue 37):
malformed CDR on its inputs, and each path of ``on_outcome`` (primed, initialised, held then
rejected as an outlier or taken as a restart, no torque input yet).

The node is built on its own rclpy Context (``test_parameters_in_process``'s fixture); its
outputs are caught by replacing ``publish`` and the diagnostics publisher; the log lines are
what rcutils writes to stderr (``capfd``). Nothing spins: each test takes well under a second
after the node's construction.
"""

import numpy as np
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from almega_fto_ros.nodes.diagnostics import WARN
from almega_fto_ros.nodes.observer_node import FtoObserver

from test_parameters_in_process import (cdr_state, K, NS, observer_values, offline_estimates,
                                        Q, TAU, V)
from test_parameters_in_process import ros  # noqa: F401  (the fixture)

NAMES = ['joint_1', 'joint_2', 'joint_3']
#: The detector off: the test stream's torque is no physical run's (its residual is large).
DETECTOR_OFF = [Parameter('collision.contact_threshold', value=0.0),
                Parameter('collision.collision_threshold', value=0.0)]


class Outputs:
    """Stands in for the node's outputs: the estimates it publishes and its diagnostics."""

    def __init__(self, node: FtoObserver) -> None:
        self.estimates, self.diagnostics = [], []
        node.publish = lambda ns, q, tau_hat: self.estimates.append((ns, np.array(tau_hat)))
        node.pub_diag = self
        self.node = node

    def publish(self, msg) -> None:
        self.diagnostics.append(msg)

    def status(self) -> tuple:
        """Publish the node's diagnostics now; return (level, message, values)."""
        self.node.publish_diagnostics()
        (status,) = self.diagnostics[-1].status
        return status.level[0], status.message, {kv.key: kv.value for kv in status.values}


def state(k: int, ns: int = None, velocity: bool = True) -> bytes:
    """State ``k`` of the test stream (q, velocity, torque) at stamp ``ns`` [ns] (default:
    k ms), as CDR bytes; without its velocities if ``velocity`` is false."""
    msg = JointState(name=NAMES, position=Q[k].tolist(), effort=TAU[k].tolist(),
                     velocity=V[k].tolist() if velocity else [])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000 if ns is None
                                                            else ns, NS)
    return serialize_message(msg)


def log_lines(capfd, text: str) -> int:
    """Return how many lines of the node's log so far contain ``text``."""
    return capfd.readouterr().err.count(text)


#: Malformed payloads: truncated, only an encapsulation header, not CDR, a header with junk.
MALFORMED = (cdr_state(5)[:30], b'\x00\x01\x00\x00', b'\x07\x07junk', b'\x00\x01\x00\x00' +
             b'\xff' * 40)


def test_observer_rejects_malformed_states_counts_them_and_logs_once(ros, capfd):  # noqa: F811
    """Four malformed state payloads among good states: each rejected and counted under one
    reason (``rejected[joint_states: malformed CDR payload]`` 4, WARN), one log line (the
    throttle, made long here so that the count does not depend on the machine's speed);
    every good state is estimated, and the estimates equal an offline observer's on the good
    states alone: nothing of the bad payloads reached the state."""
    node = FtoObserver(context=ros[0], parameter_overrides=DETECTOR_OFF)
    try:
        out = Outputs(node)
        node.rejects.LOG_PERIOD = 3600.0
        capfd.readouterr()
        for k in K:
            node.on_state(cdr_state(k))
            if k == 5:
                for bad in MALFORMED:
                    node.on_state(bad)
        assert len(out.estimates) == len(K)
        got = np.array([tau for _, tau in out.estimates])
        assert np.isfinite(got).all() and np.isfinite(node.observer.tau_d_hat).all()
        np.testing.assert_allclose(got, offline_estimates(observer_values('fto_momentum')),
                                   atol=1e-9)
        level, message, values = out.status()
        assert level == WARN and message == '4 inputs rejected', (level, message)
        assert values['rejected_inputs'] == '4'
        assert values['rejected[joint_states: malformed CDR payload]'] == '4', values
        assert values['updates'] == str(len(K))
        assert log_lines(capfd, 'rejected joint_states: malformed CDR payload') == 1
    finally:
        node.destroy_node()


def test_observer_with_commands_rejects_malformed_ones_and_states_before_any(ros, capfd):  # noqa: F811,E501
    """``torque_source=command``: the first state initialises the observer (no torque
    needed), the next before any command is rejected ('no command received yet'), a
    malformed command is rejected and counted (the held command stays), a
    valid command's bytes are taken; the states after it are estimated."""
    node = FtoObserver(context=ros[0], parameter_overrides=[
        Parameter('torque_source', value='command')])
    try:
        # both inputs raw: the node gets the bytes (a typed subscription drops what rclpy
        # cannot deserialize before the node sees it)
        assert [sub.raw for sub in node.fast_lane.subscriptions] == [True, True]
        out = Outputs(node)
        node.rejects.LOG_PERIOD = 0.0
        capfd.readouterr()
        node.on_state(cdr_state(0))
        node.on_state(cdr_state(1))
        assert len(out.estimates) == 1 and node.rejects.total == 1
        good = serialize_message(Float64MultiArray(data=TAU[0].tolist()))
        node.on_command(good)
        node.on_command(good[:9])
        node.on_command(b'\x07\x07junk')
        node.on_command(serialize_message(Float64MultiArray(data=[1.0, 2.0])))
        np.testing.assert_array_equal(node.command, TAU[0])
        for k in (2, 3, 4):
            node.on_state(cdr_state(k))
        assert len(out.estimates) == 4
        _, _, values = out.status()
        assert values['rejected[joint_states: no torque input yet]'] == '1', values
        assert values['rejected[command: malformed CDR payload]'] == '2', values
        assert values['rejected[command: wrong command length]'] == '1', values
        err = capfd.readouterr().err
        assert 'rejected joint_states: no command received yet (torque_source=command)' in err
        assert err.count('rejected command: malformed CDR payload') == 2, err
        assert 'rejected command: command has 2 values, expected 3' in err, err
    finally:
        node.destroy_node()


def test_observer_outcome_paths(ros, capfd):  # noqa: F811
    """Each path of ``on_outcome``, from the node's inputs: states without velocity (the
    first primes the velocity difference: nothing published, one info line; the next
    initialises); a stamp 5 s ahead is held (nothing published, nothing rejected) and, when
    the next state continues the stream before it, rejected as an outlier stamp (counted,
    logged with its stamp); a jump the next state confirms is a gap: the held state is
    estimated then (a reset, logged; states with velocities from here: without, a reset
    primes first); a stamp backwards, held too, is confirmed by the next: the observer
    restarts (logged, initialised again). The estimates stay finite throughout."""
    node = FtoObserver(context=ros[0], parameter_overrides=DETECTOR_OFF)
    try:
        out = Outputs(node)
        node.rejects.LOG_PERIOD = 0.0
        capfd.readouterr()
        node.on_state(state(0, velocity=False))
        assert out.estimates == [] and node.rejects.total == 0             # primed
        node.on_state(state(1, velocity=False))
        assert [ns for ns, _ in out.estimates] == [1_000_000]              # initialised
        err = capfd.readouterr().err
        assert err.count('joint states without velocities: q_dot from the positions') == 1
        assert 'observer initialised from the state at t = 0.001 s' in err, err
        for k in range(2, 6):
            node.on_state(state(k, velocity=False))
        assert len(out.estimates) == 5
        # an outlier stamp: held, then rejected when the stream continues before it
        node.on_state(state(6, ns=6_000_000 + 5 * NS, velocity=False))
        assert len(out.estimates) == 5 and node.stream.holding
        node.on_state(state(6, velocity=False))
        assert [ns for ns, _ in out.estimates][-1] == 6_000_000
        assert node.rejects.counts == {'joint_states: outlier stamp': 1}
        assert node.stream.stamp_outliers == 1
        assert 'rejected joint_states: outlier stamp 5.006000000 s (the next state continued ' \
            'the stream before it)' in capfd.readouterr().err
        # a jump that the next state confirms (with velocities from here): the held state is
        # estimated, after a reset
        for k, ns in ((7, 7_000_000 + 5 * NS), (8, 8_000_000 + 5 * NS)):
            node.on_state(state(k, ns=ns))
        assert [ns for ns, _ in out.estimates][-2:] == [7_000_000 + 5 * NS, 8_000_000 + 5 * NS]
        assert 'observer reset: gap of 5.001 s' in capfd.readouterr().err
        # a stamp backwards: a new stream, the observer restarts from it
        node.on_state(state(9))          # held too (a jump back), decided by the next
        node.on_state(state(10))
        assert [ns for ns, _ in out.estimates][-2:] == [9_000_000, 10_000_000]
        err = capfd.readouterr().err       # (the 'initialised' line is throttled to 1 s)
        assert 'observer reset: stamp went backwards by 4.999 s' in err, err
        assert node.rejects.total == 1
        assert np.isfinite(np.array([tau for _, tau in out.estimates])).all()
        _, _, values = out.status()
        assert values['stamp_outliers'] == '1' and int(values['restarts_detected']) >= 1, \
            values
    finally:
        node.destroy_node()
