"""The controller fed bad input on the wire, and the simulator fed a malformed command.

``effort_controller`` runs as a real process with disturbance compensation on (so it takes the
observer's estimates too); the test publishes its states and estimates. Bad states (NaN,
wrong length, unknown joint, a truncated CDR payload) and bad estimates (NaN, a missing joint)
are rejected: counted in its diagnostics' ``rejected_inputs``, logged (``rejected
answering good states. ``almega_sim`` gets a truncated command payload and an infinite command.
"""

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rostest import ROOT, Collector, ros_env, start, stop, unique_domain

NS = 1_000_000_000
NAMES = ['joint_1', 'joint_2', 'joint_3']
COMMANDS = '/effort_controller/commands'
CONTROLLER = ['-m', 'almega_fto_ros.nodes.controller_node', '--ros-args',
              '--params-file', str(ROOT / 'config' / 'almega_fto.yaml'),
              '--params-file', str(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml')]


def joint_state(k, q=(0.1, 0.2, 0.3), v=(0.0, 0.0, 0.0), names=NAMES, effort=(0.0, 0.0, 0.0)):
    """A JointState at sample k of a 1 kHz stream."""
    msg = JointState(name=list(names))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, NS)
    msg.position, msg.velocity, msg.effort = list(q), list(v), list(effort)
    return msg


def wait(predicate, timeout, what):
    """Wait for an event: ``predicate()`` true within ``timeout`` [s]."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what() if callable(what) else what
        time.sleep(0.02)


def diag(col, name):
    """Return the newest diagnostics key-values of node ``name`` (empty if none yet)."""
    with col.lock:
        msgs = list(col.msgs['/diagnostics'])
    for msg in reversed(msgs):
        for status in msg.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values}
    return {}


def test_controller_rejects_bad_states_and_estimates_counts_and_logs_them(tmp_path):
    """Four bad states (one a truncated CDR payload) and three bad estimates (one truncated:
    the estimate subscription is raw too since 2026-12-25; a typed one let rclpy drop it
    unseen): seven rejected inputs in the diagnostics, the log names both topics (a topic's
    rejects do not hide the other's), no command for a bad state, and the good states before
    and after get theirs (the node keeps running)."""
    domain = unique_domain()
    col = Collector(domain, {COMMANDS: Float64MultiArray, '/diagnostics': DiagnosticArray})
    states = col.node.create_publisher(JointState, '/joint_states', 100)
    estimates = col.node.create_publisher(JointState, '/fto_observer/external_joint_torques',
                                          100)
    log = tmp_path / 'controller.log'
    compensate = tmp_path / 'compensate.yaml'
    compensate.write_text('effort_controller:\n  ros__parameters:\n'
                          '    compensate_disturbance: true\n')
    proc = start(CONTROLLER + ['--params-file', str(compensate)], ros_env(domain), log)
    try:
        wait(lambda: states.get_subscription_count() >= 1
             and estimates.get_subscription_count() >= 1 and col.matched(), 60,
             lambda: (states.get_subscription_count(), estimates.get_subscription_count(),
                      {t: s.get_publisher_count() for t, s in col.subs.items()},
                      log.read_text()[-2000:]))
        # state 0 until its first command: the controller's publisher is matched then too
        first = col.prime(lambda: states.publish(joint_state(0)), COMMANDS, 20)
        assert first >= 1, log.read_text()[-2000:]
        truncated = serialize_message(joint_state(1))[:40]
        bad_states = [joint_state(1, q=(float('nan'), 0.2, 0.3)),
                      joint_state(1, q=(0.1, 0.2)),
                      joint_state(1, names=['joint_1', 'joint_2', 'joint_9']),
                      truncated]
        for msg in bad_states:
            states.publish(msg)
        estimates.publish(joint_state(1, effort=(1.0, float('nan'), 0.0)))
        estimates.publish(joint_state(1, names=['joint_1', 'joint_2'], q=(0, 0), v=(0, 0),
                                      effort=(1.0, 2.0)))
        estimates.publish(serialize_message(joint_state(1))[:40])   # a truncated estimate
        states.publish(joint_state(2))
        assert col.wait_for(COMMANDS, first + 1, 20), log.read_text()[-2000:]
        wait(lambda: int(diag(col, '/effort_controller').get('rejected_inputs', 0)) >= 7
             and int(diag(col, '/effort_controller')['commands_published']) >= first + 1, 30,
             (diag(col, '/effort_controller'), log.read_text()[-2000:]))
        values = diag(col, '/effort_controller')
        assert proc.poll() is None, log.read_text()[-2000:]
    finally:
        stop(proc)
        col.close()
    text = log.read_text()
    assert int(values['rejected_inputs']) == 7, values
    # one line per input and second (nodes/diagnostics.py's Rejects): each topic is named
    assert 'rejected joint_states: ' in text, text[-2000:]
    assert 'rejected external_joint_torques: ' in text, text[-2000:]
    # the good ones only, each answered (state 0 once or more, state 2)
    assert int(values['states_received']) == int(values['commands_published']) >= 2, values
    commands = col.msgs[COMMANDS]
    assert len(commands) == first + 1 and all(np.all(np.isfinite(m.data)) for m in commands)


def simulator_fed(tmp_path, *bad) -> tuple:
    """Start ``almega_sim`` (real time, 100 Hz), publish the ``bad`` commands (messages or raw
    CDR bytes), then a valid one; return (its diagnostics once it counted the valid command,
    its log)."""
    domain = unique_domain()
    col = Collector(domain, {'/joint_states': JointState, '/diagnostics': DiagnosticArray})
    commands = col.node.create_publisher(Float64MultiArray, COMMANDS, 100)
    log = tmp_path / 'sim.log'
    proc = start(['-m', 'almega_fto_ros.nodes.sim_node', '--ros-args', '--params-file',
                  str(ROOT / 'config' / 'almega_fto.yaml'), '--params-file',
                  str(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml'),
                  '-p', 'wait_subscribers:=1', '-p', 'rate_hz:=100.0'], ros_env(domain), log)
    try:
        wait(lambda: commands.get_subscription_count() >= 1, 60, log.read_text())
        wait(lambda: diag(col, '/almega_sim'), 60, log.read_text())
        for command in bad:
            commands.publish(command)
        commands.publish(Float64MultiArray(data=[0.0, 300.0, 50.0]))
        wait(lambda: int(diag(col, '/almega_sim').get('commands_received', 0)) >= 1, 30,
             lambda: (diag(col, '/almega_sim'), log.read_text()[-2000:]))
        # the diagnostics after the valid command: every bad one before it was seen
        n = len(col.msgs['/diagnostics'])
        wait(lambda: len(col.msgs['/diagnostics']) > n + 1, 30, 'no diagnostics')
        values = diag(col, '/almega_sim')
        assert proc.poll() is None, log.read_text()[-2000:]
    finally:
        stop(proc)
        col.close()
    return values, log.read_text()


def test_simulator_rejects_an_infinite_command(tmp_path):
    """``almega_sim`` given a command with an infinite torque: rejected, counted under its
    reason, logged; the valid command after it is taken and the node keeps running."""
    values, text = simulator_fed(tmp_path, Float64MultiArray(data=[0.0, float('inf'), 0.0]))
    assert int(values['rejected_commands']) == 1, values
    assert int(values['commands_received']) == 1, values
    assert 'rejected command: non-finite command value' in text, text[-2000:]


def test_simulator_counts_a_malformed_command(tmp_path):
    """A truncated CDR command and one that is not CDR are rejected, counted and logged (once:
    the log is throttled per input) like any bad command. Its command subscription was typed
    until 2026-12-25: rclpy dropped such a payload before the node saw it; it takes the CDR
    bytes now and decodes them itself (``conversions.check_command_cdr``)."""
    truncated = serialize_message(Float64MultiArray(data=[1.0, 2.0, 3.0]))[:10]
    values, text = simulator_fed(tmp_path, truncated, b'\x07\x07 not CDR at all')
    assert int(values['rejected_commands']) == 2, (values, text[-2000:])
    assert int(values['commands_received']) == 1, values
    assert text.count('rejected command: malformed CDR payload') == 1, text[-2000:]
