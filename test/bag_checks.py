"""The recording tests' messages and their independent readers (test_bags.py, test_recording.py).

Every bag is checked with readers that share no code with the writer: mcap-ros2-support
(``mcap_ros2``), rosbags, and mcap's own seeking reader for the summary. CDR payloads are
produced by rosbags (never by ``rclpy.serialization``, which appends garbage).
"""

from pathlib import Path
from typing import Dict, List, Optional
import warnings

with warnings.catch_warnings():  # the module's docstring is a DeprecationWarning
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from almega_fto_ros.recording import BagWriter, OfferedQos, read_bag

JAZZY = get_typestore(Stores.ROS2_JAZZY)

#: The project's recorded topics and their types (docs/ROS.md, "Topics").
TOPICS = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/effort_controller/commands': 'std_msgs/msg/Float64MultiArray',
    '/fto_observer/external_wrench': 'geometry_msgs/msg/WrenchStamped',
    '/fto_observer/collision': 'std_msgs/msg/Bool',
}
JOINTS = ['joint_1', 'joint_2', 'joint_3']


# -- the published values, and how each reader's message is reduced to them ------------------

def expected(topic: str, i: int) -> tuple:
    """Return the field values of message ``i`` on ``topic`` as the publisher sends them."""
    if topic == '/joint_states':
        return (1000 + i, (i * 7919) % 1_000_000_000, 'base_link', tuple(JOINTS),
                (0.001 * i, -0.5 * i, 3.0), (float(i), 0.0, -float(i)), (0.25 * i, 0.5, 1.5))
    if topic == '/effort_controller/commands':
        return (('joints', 3, 3),), 0, (i + 0.1, i + 0.2, -float(i))
    if topic == '/fto_observer/external_wrench':
        return (2000 + i, i, 'base_link', (float(i), 2.0 * i, 3.0 * i), (-float(i), 0.5, 0.25))
    if topic == '/fto_observer/collision':
        return (i % 3 == 0,)
    raise KeyError(topic)


def expected_stamp_ns(topic: str, i: int) -> Optional[int]:
    """Return header.stamp [ns] of message ``i``, or None for an unstamped type."""
    values = expected(topic, i)
    if topic in ('/joint_states', '/fto_observer/external_wrench'):
        return values[0] * 1_000_000_000 + values[1]
    return None


def _floats(values) -> tuple:
    return tuple(float(v) for v in values)


def reduce(topic: str, msg) -> tuple:
    """Reduce a decoded message (any reader: attribute access) to the ``expected`` tuple."""
    if topic == '/joint_states':
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                tuple(msg.name), _floats(msg.position), _floats(msg.velocity),
                _floats(msg.effort))
    if topic == '/effort_controller/commands':
        return (tuple((d.label, d.size, d.stride) for d in msg.layout.dim),
                msg.layout.data_offset, _floats(msg.data))
    if topic == '/fto_observer/external_wrench':
        w = msg.wrench
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                (w.force.x, w.force.y, w.force.z), (w.torque.x, w.torque.y, w.torque.z))
    if topic == '/fto_observer/collision':
        return (bool(msg.data),)
    if topic == '/rosout':
        return (msg.name, msg.msg)
    # another topic: decoded, nothing more to compare than the type's own name (rosbags names
    # its classes pkg__msg__Type: a /parameter_events message was recorded on a CI run)
    return (type(msg).__name__.rsplit('__', 1)[-1],)


def rosbags_message(topic: str, i: int):
    """Build message ``i`` of ``topic`` as a rosbags object (for CDR bytes without rclpy)."""
    t = JAZZY.types
    values = expected(topic, i)
    if topic == '/joint_states':
        sec, nsec, frame, names, pos, vel, eff = values
        return t['sensor_msgs/msg/JointState'](
            header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
                sec=sec, nanosec=nsec), frame_id=frame), name=list(names),
            position=np.array(pos), velocity=np.array(vel), effort=np.array(eff))
    if topic == '/effort_controller/commands':
        dims, offset, data = values
        layout = t['std_msgs/msg/MultiArrayLayout'](
            dim=[t['std_msgs/msg/MultiArrayDimension'](label=a, size=b, stride=c)
                 for a, b, c in dims], data_offset=offset)
        return t['std_msgs/msg/Float64MultiArray'](layout=layout, data=np.array(data))
    if topic == '/fto_observer/external_wrench':
        sec, nsec, frame, force, torque = values
        v3 = t['geometry_msgs/msg/Vector3']
        return t['geometry_msgs/msg/WrenchStamped'](
            header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
                sec=sec, nanosec=nsec), frame_id=frame),
            wrench=t['geometry_msgs/msg/Wrench'](force=v3(*force), torque=v3(*torque)))
    return t['std_msgs/msg/Bool'](data=values[0])


def cdr(topic: str, i: int) -> bytes:
    """Return the CDR bytes of message ``i`` of ``topic`` (serialized by rosbags)."""
    return bytes(JAZZY.serialize_cdr(rosbags_message(topic, i), TOPICS[topic]))


def write_test_bag(path: Path, count: int, **options) -> Dict[str, List[int]]:
    """Write ``count`` messages per project topic with BagWriter; return log times per topic."""
    log_times: Dict[str, List[int]] = {topic: [] for topic in TOPICS}
    with BagWriter(path, **options) as writer:
        channels = {topic: writer.add_topic(topic, type_name, [OfferedQos(
            history='keep_last', depth=100)], type_hash=JAZZY.hash_rihs01(type_name))
            for topic, type_name in TOPICS.items()}
        for i in range(count):
            for topic, channel in channels.items():
                log_time = 5_000_000_000_000 + i * 1_000_000 + len(log_times[topic])
                writer.write_channel(channel, cdr(topic, i), log_time,
                                     publish_time_ns=log_time - 10, sequence=i + 1)
                log_times[topic].append(log_time)
    return log_times


def read_with_all_readers(path: Path) -> Dict[str, Dict[str, list]]:
    """Read a closed bag with read_bag, mcap_ros2 and rosbags; return reduced values per topic."""
    results: Dict[str, Dict[str, list]] = {'read_bag': {}, 'mcap_ros2': {}, 'rosbags': {}}
    for m in read_bag(path):
        results['read_bag'].setdefault(m.topic, []).append(reduce(m.topic, m.msg))
    for m in read_ros2_messages(str(path)):
        results['mcap_ros2'].setdefault(m.channel.topic, []).append(
            reduce(m.channel.topic, m.ros_msg))
    # rosbags: deserialize with its own Jazzy definitions (strict CDR size check) and with the
    # types it parses from our schema text (AnyReader registers those).
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            own = reader.deserialize(raw, connection.msgtype)
            builtin = JAZZY.deserialize_cdr(raw, connection.msgtype)
            assert reduce(connection.topic, own) == reduce(connection.topic, builtin)
            results['rosbags'].setdefault(connection.topic, []).append(
                reduce(connection.topic, own))
    return results


def first_difference(a: Dict[str, list], b: Dict[str, list]) -> str:
    """Return where two readers' ``{topic: values}`` first differ (a short assertion message:
    pytest's own diff of two bags' values takes minutes)."""
    for topic in sorted(set(a) | set(b)):
        x, y = a.get(topic), b.get(topic)
        if x == y:
            continue
        if x is None or y is None or len(x) != len(y):
            counts = [None if z is None else len(z) for z in (x, y)]
            return f'{topic}: {counts[0]} vs {counts[1]} messages'
        k = next(i for i, (u, v) in enumerate(zip(x, y)) if u != v)
        return f'{topic}[{k}]: {x[k]!r:.300} vs {y[k]!r:.300}'
    return 'no difference'
