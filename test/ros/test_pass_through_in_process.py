"""Malformed CDR on the topics of the nodes that never decode (issue 37): ``mcap_recorder``
and the ``live`` view pass the bytes on as received, by design (raw subscriptions: no decode
on their hot path). Built in the test process (``test_parameters_in_process``'s fixture),
spun with the nodes' own :class:`~almega_fto_ros.nodes.executor.Spinner`, they take four
malformed payloads among good states: each is counted like any message, recorded / forwarded
byte for byte, and the node goes on; the bag's readers set them aside and count them
(``read_joint_stream``'s ``malformed CDR``), as the observer rejects them on the wire
(``test_observer_in_process``).
"""

import time

from mcap.reader import make_reader
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from almega_fto_ros.nodes.executor import Spinner
from almega_fto_ros.recording.samples import read_joint_stream

from foxclient import FoxgloveClient
from test_observer_in_process import MALFORMED
from test_parameters_in_process import cdr_state
from test_parameters_in_process import ros  # noqa: F401  (the fixture)

TOPIC = '/joint_states'
#: Good states around the malformed payloads, as published (CDR bytes).
SENT = [cdr_state(k) for k in range(5)] + list(MALFORMED) + [cdr_state(k) for k in range(5, 10)]


def spin_until(spinner: Spinner, predicate, what, timeout: float = 30.0) -> None:
    """Spin the nodes until ``predicate()`` holds (an event; ``timeout`` [s] is generous)."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what() if callable(what) else what
        spinner.spin_once(0.05)


def test_recorder_records_malformed_payloads_as_received(ros, tmp_path):  # noqa: F811
    """The recorder records all 14 payloads in order, byte for byte; the stream reader keeps
    the 10 states and counts the 4 others as ``malformed CDR`` (about 1 s)."""
    from almega_fto_ros.nodes.recorder_node import McapRecorder
    context, executor, client = ros
    bag = tmp_path / 'raw.mcap'
    node = McapRecorder(context=context, parameter_overrides=[
        Parameter('output', value=str(bag)), Parameter('topics', value=[TOPIC]),
        Parameter('discovery_period', value=0.05)])
    executor.add_node(node)
    pub = client.create_publisher(JointState, TOPIC, 100)
    spinner = Spinner(executor, [node])
    try:
        spin_until(spinner, lambda: pub.get_subscription_count() >= 1, 'recorder never subscribed')
        for data in SENT:
            pub.publish(data)
        spin_until(spinner, lambda: node.writer.topic_counts().get(TOPIC, 0) >= len(SENT),
                   lambda: node.writer.topic_counts())
        counts = node.finish()
    finally:
        executor.remove_node(node)
        node.destroy_node()
    assert counts == {TOPIC: len(SENT)}
    with open(bag, 'rb') as f:
        assert [m.data for _, _, m in make_reader(f).iter_messages()] == SENT
    stream = read_joint_stream(bag, progress=False, truth_topic=None)
    assert len(stream.t) == 10 and stream.skipped == {'malformed CDR': len(MALFORMED)}


def test_live_view_forwards_malformed_payloads_as_received(ros):  # noqa: F811
    """A Foxglove client subscribed to the states gets all 14 payloads byte for byte; the
    node counts 14 received and forwarded and takes the next good state (about 1 s)."""
    from almega_fto_ros.nodes.live_node import LiveNode
    context, executor, client = ros
    node = LiveNode(context=context, parameter_overrides=[
        Parameter('port', value=0), Parameter('topics', value=[TOPIC]),
        Parameter('discovery_period', value=0.05)])
    executor.add_node(node)
    pub = client.create_publisher(JointState, TOPIC, 100)
    spinner = Spinner(executor, [node])
    fox = None
    try:
        spin_until(spinner, lambda: TOPIC in node._channels, 'never advertised')
        fox = FoxgloveClient(node.url, [TOPIC])
        spin_until(spinner, lambda: pub.get_subscription_count() >= 1,
                   'the live node never subscribed for its client')
        for data in SENT:
            pub.publish(data)
        spin_until(spinner, lambda: fox.count(TOPIC) >= len(SENT),
                   lambda: (fox.count(TOPIC), node.counters()))
        with fox.lock:
            assert [p for _, p in fox.messages[TOPIC]] == SENT
        pub.publish(cdr_state(10))
        spin_until(spinner, lambda: fox.count(TOPIC) > len(SENT), 'no state after them')
        values = node.counters()
        assert values['received'] == values['forwarded'] == len(SENT) + 1, values
    finally:
        if fox is not None:
            fox.close()
        executor.remove_node(node)
        node.close()
        node.destroy_node()
