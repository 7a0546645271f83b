"""Lockstep writers wait for their readers (``nodes/lockstep.py``), nodes built in the test
process (``test_parameters_in_process``'s fixture: own Context, own domain).

A reliable, volatile sample written before its writer has matched a reader never reaches that
reader; a lockstep run that loses one stalls for good (the hang of a ``bringup --scenario
contact --mode lockstep`` run: the observer's first collision flag never reached the
controller). With ``lockstep_readers`` the first message of a session waits until the output
has matched its readers: shown here event by event (the observer holds its first flag, the
simulator its first state, while no reader exists; a reader created then gets it), the bounded
wait ending with a warning, real time never waiting, a malformed entry refused, and the
controller saying what a held state waits for.
"""

import threading
import time

import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Bool

from almega_fto_ros.errors import ParameterError
from almega_fto_ros.nodes import lockstep
from almega_fto_ros.nodes.controller_node import EffortController
from almega_fto_ros.nodes.observer_node import FtoObserver
from almega_fto_ros.nodes.qos import STATE_QOS

from test_observer_in_process import DETECTOR_OFF
from test_parameters_in_process import cdr_state
from test_parameters_in_process import ros  # noqa: F401  (the fixture)

#: Polls of an event the test waits for (1 ms each: a stuck wait fails, never hangs).
POLLS = 30_000


def lockstep_params(readers, timeout: float = 600.0, **extra) -> list:
    """Parameter overrides of a lockstep node with ``lockstep_readers`` ``readers``."""
    return [Parameter('mode', value='lockstep'), Parameter('lockstep_readers', value=readers),
            Parameter('lockstep_match_timeout', value=timeout),
            *(Parameter(k.replace('__', '.'), value=v) for k, v in extra.items())]


def until(condition, spin=None) -> bool:
    """Poll ``condition`` (spinning ``spin``, an executor, meanwhile); return whether it came."""
    for _ in range(POLLS):
        if condition():
            return True
        if spin is not None:
            spin.spin_once(timeout_sec=0.001)
        else:
            time.sleep(0.001)
    return condition()


def test_observer_holds_its_first_flag_until_the_reader_is_matched(ros, capfd):  # noqa: F811
    """``collision=1`` and no reader of ``/fto_observer/collision``: the first state's outputs
    are held (the callback waits, nothing is published); a reader created then matches, the
    callback goes on, and that reader gets the first flag. The next state does not wait."""
    context, executor, client = ros
    node = FtoObserver(context=context, parameter_overrides=DETECTOR_OFF + lockstep_params(
        ['collision=1'], output_rate_hz=0.0))    # every output with every state, as bringup
    try:
        assert node.pub_collision.get_subscription_count() == 0
        first = threading.Thread(target=node.on_state, args=(cdr_state(0),))
        first.start()
        assert until(lambda: node.readers.waits == 1)      # the first state is waiting
        assert first.is_alive() and node.last_stamp_ns == -1   # and nothing was published
        flags = []
        client.create_subscription(Bool, '/fto_observer/collision', flags.append, STATE_QOS)
        assert until(lambda: not first.is_alive() and flags, executor), flags
        first.join()
        assert [f.data for f in flags] == [False]
        assert node.readers.timeouts == 0 and node.last_stamp_ns == 0
        node.on_state(cdr_state(1))                          # matched: no wait
        assert until(lambda: len(flags) == 2, executor)
        assert node.readers.waits == 1
        values = node.readers.diagnostics()
        assert values['lockstep_readers'] == '/fto_observer/collision 1/1', values
        assert values['match_waits'] == 1 and values['match_timeouts'] == 0
        err = capfd.readouterr().err
        assert 'until every output had matched its readers (lockstep_readers)' in err, err
    finally:
        node.destroy_node()


def test_the_wait_is_bounded_and_warns_and_a_new_session_waits_again(ros, capfd):  # noqa: F811
    """``commands=1``, no reader, ``lockstep_match_timeout`` 0.2 s: the first command is
    published after the timeout with a warning naming the topic, the readers matched and
    those expected; the states after it do not wait; a new session (the stamps go back)
    waits again."""
    node = EffortController(context=ros[0],
                            parameter_overrides=lockstep_params(['commands=1'], timeout=0.2))
    try:
        capfd.readouterr()
        for k in range(3):
            node.on_state(cdr_state(k))
        assert node.commands == 3
        assert (node.readers.waits, node.readers.timeouts) == (1, 1)
        err = capfd.readouterr().err
        assert err.count('lockstep: publishing the first message on /effort_controller/'
                         'commands with 0 of 1 readers matched after') == 1, err
        node.on_state(cdr_state(0))                          # a restarted simulator
        assert node.commands == 4 and node.readers.timeouts == 2
    finally:
        node.destroy_node()


def test_real_time_never_waits_and_a_malformed_entry_is_refused(ros):  # noqa: F811
    """Real time: ``lockstep_readers`` is ignored (no gate, no wait). A malformed entry (an
    unknown output, a count that is not a non-negative integer, an output twice) is refused
    at start, naming the parameter and the outputs the node has."""
    node = EffortController(context=ros[0], parameter_overrides=[
        Parameter('lockstep_readers', value=['commands=5'])])
    try:
        node.on_state(cdr_state(0))
        assert node.commands == 1 and node.readers.gates == [] and node.readers.waits == 0
        assert node.readers.diagnostics() == {}
    finally:
        node.destroy_node()
    for bad in (['comands=1'], ['commands=-1'], ['commands'], ['commands=1', 'commands=2']):
        with pytest.raises(ParameterError) as info:
            lockstep.parse_readers(bad, ['commands'])
        assert info.value.name == 'lockstep_readers' and "['commands']" in str(info.value)
    assert lockstep.parse_readers(['~/collision=2', '', 'external_torque=0'],
                                  ['collision', 'external_torque']) == {
        'collision': 2, 'external_torque': 0}


def test_a_held_lockstep_state_says_what_it_waits_for(ros, capfd):  # noqa: F811
    """Lockstep with a reaction: the state waits for the observer's collision flag, which the
    controller's diagnostics (``lockstep_waiting``) and, once per held state after
    LOCKSTEP_STALL, a warning name (topic, flags received, publishers seen); the flag
    answers the state."""
    node = EffortController(context=ros[0], parameter_overrides=lockstep_params(
        [''], reaction__strategy='float'))
    try:
        node.on_state(cdr_state(0))
        assert node.commands == 0
        waiting = node.waiting_for()
        assert waiting == ("the observer's answer to the state at t = 0 s: its collision flag "
                           'on /fto_observer/collision (0 received, 0 publisher(s) seen)'), waiting
        capfd.readouterr()
        node.check_stall()
        node.pending_since -= lockstep.LOCKSTEP_STALL + 1.0
        node.check_stall()
        node.check_stall()
        err = capfd.readouterr().err
        assert err.count('lockstep: no command for') == 1 and waiting in err, err
        node.on_flag(Bool(data=False))
        assert node.commands == 1 and node.waiting_for() == 'nothing'
        assert node.flags_received == 1
    finally:
        node.destroy_node()


def test_the_simulators_first_state_waits_for_its_ground_truths_reader(ros):  # noqa: F811
    """The simulator with ``true_disturbance=1`` (its peers taken as ready): the first state
    is held until a reader of ``/almega_sim/true_disturbance`` is matched, which then gets the
    state at t = 0."""
    from sensor_msgs.msg import JointState
    from almega_fto_ros.nodes.sim_node import AlmegaSim
    context, executor, client = ros
    node = AlmegaSim(context=context, parameter_overrides=lockstep_params(
        ['true_disturbance=1']))
    try:
        node.peers_ready = lambda: True
        first = threading.Thread(target=node.try_start)
        first.start()
        assert until(lambda: node.readers.waits == 1)
        assert first.is_alive() and node.published == 0
        truths = []
        client.create_subscription(JointState, '/almega_sim/true_disturbance', truths.append,
                                   STATE_QOS)
        assert until(lambda: not first.is_alive() and truths, executor), truths
        first.join()
        assert node.published == 1 and node.readers.timeouts == 0
        stamp = truths[0].header.stamp
        assert (stamp.sec, stamp.nanosec) == (0, 0)
    finally:
        node.destroy_node()
