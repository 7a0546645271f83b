"""The controller node's collision reaction on the wire: the real-arm action (a Trigger or
SetBool service called on the flag's rising edge, once per collision, not again while latched),
``~/reaction``, ``~/reset`` and the reaction's command.

The controller runs as a real process; the test publishes the states and the observer's flag and
serves the reaction service.
"""

import json
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from rostest import (ROOT, Collector, OtherLoad, ros_env, start, start_paused_bringup, stop,
                     unique_domain)

NS = 1_000_000_000
NAMES = ['joint_1', 'joint_2', 'joint_3']
SERVICE = '/test_arm/stop'
REACTION = '/effort_controller/reaction'
COMMANDS = '/effort_controller/commands'


def state(k):
    """A JointState at sample k of a 1 kHz stream, the arm at rest at q = (0.1, 0.2, 0.3)."""
    msg = JointState(name=list(NAMES))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, NS)
    msg.position = [0.1, 0.2, 0.3]
    msg.velocity = [0.0, 0.0, 0.0]
    msg.effort = [0.0, 0.0, 0.0]
    return msg


def wait(predicate, timeout, what):
    """Wait for an event (not for a time): ``predicate()`` true within ``timeout`` [s]."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what
        time.sleep(0.02)


def last_reaction(col):
    """Return the key-values of the newest ``~/reaction`` message."""
    msgs = col.msgs[REACTION]
    return {kv.key: kv.value for kv in msgs[-1].status[0].values} if msgs else {}


def diag(col):
    """Return the newest key-values of the controller in /diagnostics."""
    for msg in reversed(col.msgs['/diagnostics']):
        for status in msg.status:
            if status.name == '/effort_controller':
                return {kv.key: kv.value for kv in status.values}
    return {}


@pytest.mark.parametrize('kind', ['trigger', 'set_bool'])
def test_service_called_once_per_collision_and_not_again_while_latched(tmp_path, kind):
    """Strategy stop with a real-arm service: the rising edge calls the service once and the
    next command holds the position; the flag toggling while latched calls nothing; after
    ~/reset a new collision calls it again; the stop topic gets one message per collision."""
    domain = unique_domain()
    col = Collector(domain, {REACTION: DiagnosticArray, COMMANDS: Float64MultiArray,
                             '/diagnostics': DiagnosticArray, '/test_arm/stop_cmd': Empty})
    calls = []
    lock = threading.Lock()
    srv_type = SetBool if kind == 'set_bool' else Trigger

    def serve(request, response):
        with lock:
            calls.append(getattr(request, 'data', None))
        response.success = True
        return response

    col.node.create_service(srv_type, SERVICE, serve)
    pub_state = col.node.create_publisher(JointState, '/joint_states', 100)
    pub_flag = col.node.create_publisher(Bool, '/fto_observer/collision', 10)
    args = ['-m', 'almega_fto_ros.nodes.controller_node', '--ros-args',
            '--params-file', str(ROOT / 'config' / 'almega_fto.yaml'),
            '--params-file', str(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml'),
            '-p', 'reaction.strategy:=stop', '-p', f'reaction.service:={SERVICE}',
            '-p', f'reaction.service_type:={kind}', '-p', 'reaction.service_value:=false',
            '-p', 'reaction.stop_topic:=/test_arm/stop_cmd']
    proc = start(args, ros_env(domain), tmp_path / 'controller.log')
    log = tmp_path / 'controller.log'
    k = [0]

    def send_state():
        n = len(col.msgs[COMMANDS])
        pub_state.publish(state(k[0]))
        k[0] += 1
        wait(lambda: len(col.msgs[COMMANDS]) > n, 20, log.read_text())

    def ncalls():
        with lock:
            return len(calls)

    try:
        wait(lambda: pub_state.get_subscription_count() >= 1
             and pub_flag.get_subscription_count() >= 1 and col.matched(), 30,
             log.read_text())
        # state 0 until its first command (the controller's publisher matched too)
        assert col.prime(lambda: pub_state.publish(state(0)), COMMANDS, 20), log.read_text()
        k[0] = 1
        tracking = np.array(col.msgs[COMMANDS][-1].data)
        pub_flag.publish(Bool(data=True))
        wait(lambda: ncalls() == 1, 20, log.read_text())
        wait(lambda: last_reaction(col).get('reaction_flag') == 'True', 20, log.read_text())
        send_state()
        # ~/reaction follows the command that started the reaction (another topic: it may
        # arrive after it)
        wait(lambda: last_reaction(col).get('reaction_mode') == 'stopping', 20,
             (last_reaction(col), log.read_text()))
        assert float(last_reaction(col)['flag_to_reaction_ms']) == pytest.approx(1.0)
        held = np.array(col.msgs[COMMANDS][-1].data)
        assert not np.allclose(held, tracking)   # the hold, not the sin-t reference
        if kind == 'set_bool':
            assert calls == [False]
        # the flag toggles while latched: no new call (wait until the node has seen both)
        for flag in (False, True):
            pub_flag.publish(Bool(data=flag))
            wait(lambda: diag(col).get('reaction_flag') == str(flag), 20, log.read_text())
        assert ncalls() == 1 and len(col.msgs['/test_arm/stop_cmd']) == 1
        assert diag(col)['reaction_mode'] == 'stopping'
        # ~/reset ends the reaction; the next collision calls again
        assert col.trigger('/effort_controller/reset').success
        wait(lambda: last_reaction(col).get('reaction_mode') == 'tracking', 20,
             log.read_text())
        pub_flag.publish(Bool(data=False))
        wait(lambda: diag(col).get('reaction_flag') == 'False', 20, log.read_text())
        pub_flag.publish(Bool(data=True))
        wait(lambda: ncalls() == 2, 20, log.read_text())
        wait(lambda: len(col.msgs['/test_arm/stop_cmd']) == 2, 20, log.read_text())
        wait(lambda: diag(col).get('actions_succeeded') == '2', 20, log.read_text())
        assert proc.poll() is None
    finally:
        stop(proc)
        col.close()


@pytest.mark.parametrize('strategy', ['none', 'stop', 'float', 'reflex'])
def test_contact_lockstep_with_each_strategy_equals_simulate(tmp_path, strategy):
    """``bringup --scenario contact`` in lockstep with each strategy, recorded: every command
    and every contact force equals the offline simulate run to 1e-9 (the reaction is part of
    the closed loop), and the reaction starts on the state that raised the flag."""
    from almega_fto_ros.core.closed_loop import run_closed_loop
    from almega_fto_ros.core.scenario import load_scenario
    from almega_fto_ros.recording.reader import read_bag
    bag = tmp_path / 'contact.mcap'
    domain = unique_domain()
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'contact', '--mode',
                  'lockstep', '--duration', '1.3', '--no-status', '--record', str(bag),
                  '--set', f'effort_controller.reaction.strategy={strategy}'],
                 ros_env(domain), tmp_path / 'bringup.log')
    try:
        proc.wait(300)
    finally:
        code = stop(proc)
    log = (tmp_path / 'bringup.log').read_text()
    assert code == 0, log[-3000:]
    offline = run_closed_loop(load_scenario(
        'contact', {'effort_controller': {'reaction.strategy': strategy}}), duration=1.3)
    commands = [np.array(m.msg.data) for m in read_bag(bag, [COMMANDS])]
    assert len(commands) == len(offline.t) == 1301
    worst = max(float(np.abs(c - offline.tau_cmd[k]).max()) for k, c in enumerate(commands))
    assert worst < 1e-9, worst
    force = {m.msg.header.stamp.sec * NS + m.msg.header.stamp.nanosec:
             np.array([m.msg.wrench.force.x, m.msg.wrench.force.y, m.msg.wrench.force.z])
             for m in read_bag(bag, ['/almega_sim/contact_wrench'])}
    assert len(force) == 1301
    worst = max(float(np.abs(force[int(round(t * NS))] - offline.contact_force[k]).max())
                for k, t in enumerate(offline.t))
    assert worst < 1e-9, worst
    assert offline.contact_force[:, 0].any()     # the arm did run into the body
    # report computes the contact metrics of simulate from the bag
    from almega_fto_ros.cli import report
    from almega_fto_ros.core.sim.contact import contact_metrics
    assert report.main([str(bag), '--no-plot', '--no-progress', '--json',
                        str(tmp_path / 'm.json')]) == 0
    table = json.loads((tmp_path / 'm.json').read_text())['contact']['columns']
    m = contact_metrics(offline.t, offline.contact_force, offline.penetration,
                        offline.collision, offline.reaction_delay)
    for name, value, scale in (('peak force', m.peak_force, 1.0), ('impulse', m.impulse, 1.0),
                               ('duration', m.duration, 1.0),
                               ('penetration', m.penetration, 1e3),
                               ('detection delay', m.detection_delay, 1e3)):
        assert table[name]['values'][0] == pytest.approx(value * scale, rel=1e-9), name
    reactions = [{kv.key: kv.value for kv in m.msg.status[0].values}
                 for m in read_bag(bag, [REACTION])]
    if strategy == 'none':     # no reaction, no action: the flag is not even subscribed
        assert not reactions
    else:
        flagged = float(offline.t[np.argmax(offline.collision)])
        assert float(reactions[0]['flag_time']) == pytest.approx(flagged, abs=1e-12)
        started = [r for r in reactions if r['reaction_mode'] != 'tracking']
        assert float(started[0]['flag_to_reaction_ms']) == 0.0, started[0]
        assert started[0]['reactions'] == '1'


@pytest.mark.deadline('the reaction answers within two periods of the flag at 250 Hz '
                      '(docs/collision_reaction.md)')
def test_realtime_contact_reacts_within_two_periods(tmp_path):
    """Real time at the default 250 Hz, strategy stop: the controller's first stop command
    answers a state at most two periods after the state that raised the flag. That state is
    found by running the package's detector over the observer's stamped estimates as recorded
    (the observer's own rule, replayed), so the figure does not rest on the controller's own
    measurement, which is checked against the same bound. A real-time figure: with more other
    load than CI's one busy core (:data:`rostest.CI_LOAD`) the bound is five periods."""
    from almega_fto_ros.core.scenario import build_detector, load_scenario
    domain = unique_domain()
    topics = {'/joint_states': JointState, '/fto_observer/external_joint_torques': JointState,
              REACTION: DiagnosticArray}
    col = Collector(domain, topics)
    with OtherLoad() as load:
        proc = start_paused_bringup(col, ['--scenario', 'contact', '--set',
                                          'effort_controller.reaction.strategy=stop'],
                                    ros_env(domain), tmp_path / 'bringup.log')
        try:
            def past(t):
                with col.lock:
                    js = col.msgs['/joint_states']
                    return bool(js) and (js[-1].header.stamp.sec * NS
                                         + js[-1].header.stamp.nanosec >= t * NS)
            wait(lambda: past(1.5) or proc.poll() is not None, 120,
                 'the run did not reach 1.5 s')
        finally:
            code = stop(proc)
            col.close()
    log = (tmp_path / 'bringup.log').read_text()
    assert code == 0, log[-3000:]
    period = 1.0 / 250.0
    sc = load_scenario('contact')
    detector = build_detector(sc.values['fto_observer'], 3)
    t_flag = None
    for m in sorted(col.msgs['/fto_observer/external_joint_torques'],
                    key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)):
        t = m.header.stamp.sec + m.header.stamp.nanosec / NS
        if detector.update(t, np.array(m.effort)).collision:
            t_flag = t
            break
    assert t_flag is not None and 0.9 < t_flag < 1.0, t_flag
    started = [{kv.key: kv.value for kv in m.status[0].values} for m in col.msgs[REACTION]]
    started = [r for r in started if r['reaction_mode'] == 'stopping']
    assert started, col.msgs[REACTION]
    reaction_time = float(started[0]['reaction_time'])
    periods = load.bound(2, 5)
    assert 0.0 <= reaction_time - t_flag <= periods * period + 1e-9, (
        reaction_time, t_flag, f'other load {load.cores} cores')
    assert 0.0 < float(started[0]['flag_to_reaction_ms']) <= periods * 1e3 * period + 1e-6, (
        started[0], load.cores)
