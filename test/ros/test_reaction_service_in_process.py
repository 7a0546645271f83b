"""The real-arm stop service of ``effort_controller``'s collision reaction, in the test
process (issue 37): the service absent, not answering, failing, and answering. The node and a
stand-in driver (a service on the client node of ``test_parameters_in_process``'s fixture, or
on a node nobody spins: a driver that hangs) share one Context; the collision is the flag
given to the node (``take_flag``, what its flag subscription calls); the node's timers and
the service calls run in the nodes' own :class:`~almega_fto_ros.nodes.executor.Spinner`.
``reaction.service_timeout`` is 0.2 s here (default 0.5 s); each test takes about a second.
"""

import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from almega_fto_ros.nodes.controller_node import EffortController
from almega_fto_ros.nodes.diagnostics import ERROR, OK
from almega_fto_ros.nodes.executor import Spinner

from test_parameters_in_process import cdr_state
from test_parameters_in_process import ros  # noqa: F401  (the fixture)

SERVICE = '/test_arm/stop'
TIMEOUT = 0.2


class Diagnostics:
    """Stands in for the node's /diagnostics publisher."""

    def __init__(self) -> None:
        self.msgs = []

    def publish(self, msg) -> None:
        self.msgs.append(msg)


def controller(ros):  # noqa: F811
    """The controller with the stop strategy and the real-arm service, spun with the
    client; returns (node, spinner)."""
    node = EffortController(context=ros[0], parameter_overrides=[
        Parameter('reaction.strategy', value='stop'),
        Parameter('reaction.service', value=SERVICE),
        Parameter('reaction.service_timeout', value=TIMEOUT)])
    node.pub_diag = Diagnostics()
    ros[1].add_node(node)
    node.on_state(cdr_state(0))
    return node, Spinner(ros[1], [node])


def spin_for(spinner: Spinner, predicate, what, timeout: float = 30.0) -> None:
    """Spin until ``predicate()`` holds (an event; ``timeout`` [s] is generous)."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what() if callable(what) else what
        spinner.spin_once(0.02)


def status(node) -> tuple:
    """Publish the node's diagnostics now; return (level, message, values)."""
    node.publish_diagnostics()
    (st,) = node.pub_diag.msgs[-1].status
    return st.level[0], st.message, {kv.key: kv.value for kv in st.values}


def close(ros, node) -> None:  # noqa: F811
    ros[1].remove_node(node)
    node.destroy_node()


def test_stop_service_absent_is_reported_then_called_once_it_appears(ros, capfd):  # noqa: F811
    """No driver: the collision logs 'not available'; after the timeout the controller
    reports the arm not stopped by it (actions_unavailable 1, ERROR); the driver's service
    appears and is called then, once (actions_sent 1, succeeded 1)."""
    node, spinner = controller(ros)
    try:
        calls = []
        capfd.readouterr()
        node.take_flag(1_000_000, True)
        spin_for(spinner, lambda: node.actions['unavailable'] == 1, lambda: node.actions)
        err = capfd.readouterr().err
        assert f'reaction service {SERVICE} is not available: calling it once it is' in err
        assert f'reaction service {SERVICE} still not available {TIMEOUT:g} s after the ' \
            'collision: the arm was not stopped by it' in err, err
        assert node.actions['sent'] == 0
        level, message, values = status(node)
        assert level == ERROR and '1 unavailable' in message, (level, message)
        assert values['actions_unavailable'] == '1'

        def serve(request, response):
            calls.append(request)
            response.success = True
            return response
        ros[2].create_service(Trigger, SERVICE, serve)
        spin_for(spinner, lambda: node.actions['succeeded'] == 1, lambda: node.actions)
        assert len(calls) == 1 and node.actions['sent'] == 1
        assert node.actions['unavailable'] == 1 and node.actions['failed'] == 0
    finally:
        close(ros, node)


def test_stop_service_that_never_answers_times_out(ros, capfd):  # noqa: F811
    """A driver whose node nobody spins (it hangs): the call is sent, unanswered after the
    timeout it is reported (actions_timed_out 1, ERROR, the request dropped), and the node
    goes on answering states."""
    hung = Node('hung_driver', context=ros[0])
    hung.create_service(Trigger, SERVICE, lambda request, response: response)
    node, spinner = controller(ros)
    try:
        spin_for(spinner, node.action_client.service_is_ready, 'the service never appeared')
        capfd.readouterr()
        node.take_flag(1_000_000, True)
        assert node.actions['sent'] == 1
        spin_for(spinner, lambda: node.actions['timed_out'] == 1, lambda: node.actions)
        assert f'reaction service {SERVICE} did not answer within {TIMEOUT:g} s' in \
            capfd.readouterr().err
        assert node.action_call is None
        level, message, values = status(node)
        assert level == ERROR and '1 timed out' in message, (level, message)
        commands = node.commands
        node.on_state(cdr_state(1))
        assert node.commands == commands + 1
    finally:
        close(ros, node)
        hung.destroy_node()


def test_stop_service_failing_and_succeeding_are_counted(ros, capfd):  # noqa: F811
    """A driver that refuses (success false, its message): counted as failed, logged with
    the driver's message, ERROR; after ~/reset the next collision's call succeeds. Without
    a failure the status is OK."""
    answers = [False, True]

    def serve(request, response):
        response.success = answers.pop(0)
        response.message = 'driver in protective stop' if not response.success else 'stopped'
        return response
    ros[2].create_service(Trigger, SERVICE, serve)
    node, spinner = controller(ros)
    try:
        spin_for(spinner, node.action_client.service_is_ready, 'the service never appeared')
        assert status(node)[0] == OK
        capfd.readouterr()
        node.take_flag(1_000_000, True)
        spin_for(spinner, lambda: node.actions['failed'] == 1, lambda: node.actions)
        assert f'reaction service {SERVICE} failed: driver in protective stop' in \
            capfd.readouterr().err
        level, message, _ = status(node)
        assert level == ERROR and '1 failed' in message, (level, message)
        node.on_reset(None, Trigger.Response())
        node.take_flag(2_000_000, False)
        node.take_flag(3_000_000, True)
        spin_for(spinner, lambda: node.actions['succeeded'] == 1, lambda: node.actions)
        assert node.actions == {'sent': 2, 'failed': 1, 'succeeded': 1, 'timed_out': 0,
                                'unavailable': 0}
    finally:
        close(ros, node)
