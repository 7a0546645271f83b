"""Tests of the MCAP recording: ros2msg schemas, BagWriter, read_bag and the mcap_recorder node.

Every bag is checked with readers that share no code with the writer: mcap-ros2-support
(``mcap_ros2``), rosbags, and mcap's own seeking reader for the summary. CDR payloads of the
pure tests are produced by rosbags (never by ``rclpy.serialization``, which appends garbage).

The ROS tests run the recorder (and a test publisher) as subprocesses, each test on its own
``ROS_DOMAIN_ID`` with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

Run as a script, this file is also the test publisher and a small benchmark:

    PYTHONPATH=. python test/ros/test_recording.py publish --count N --rate HZ [--pause-after K]
    PYTHONPATH=. python test/ros/test_recording.py bench --rate HZ --seconds S

(``--rate``: messages per second on each of the four topics).
"""

import argparse
import itertools
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional
import warnings

from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
with warnings.catch_warnings():  # the module's docstring is a DeprecationWarning
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

from almega_fto_ros.errors import AlmegaFtoError, ParameterError
from almega_fto_ros.recording import (BagError, BagReader, BagWriter, header_stamp_ns,
                                      message_schema, OfferedQos, offered_qos_yaml, read_bag,
                                      read_metadata, ReadStats, SchemaBuilder, SchemaError)
from almega_fto_ros.recording.reader import count_messages
from almega_fto_ros.recording.schema import SEPARATOR
from almega_fto_ros.recording.writer import DURATION_INFINITE_NS

ROOT = Path(__file__).resolve().parents[2]
JAZZY = get_typestore(Stores.ROS2_JAZZY)

#: The project's recorded topics and their types (INTERFACES.md).
TOPICS = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/effort_controller/commands': 'std_msgs/msg/Float64MultiArray',
    '/fto_observer/external_wrench': 'geometry_msgs/msg/WrenchStamped',
    '/fto_observer/collision': 'std_msgs/msg/Bool',
}
JOINTS = ['joint_1', 'joint_2', 'joint_3']

# Domain ids of this run: 4 consecutive ids in [100, 231], derived from the pid.
_DOMAIN_BASE = 100 + (os.getpid() % 33) * 4
_DOMAINS = itertools.count(_DOMAIN_BASE)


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
    return (type(msg).__name__,)  # another topic: decoded, nothing more to compare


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


# -- schema ------------------------------------------------------------------------------------

def _msg_lines(text: str) -> List[str]:
    return [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]


def test_joint_state_schema_has_header_and_time_after_separators():
    """JointState: own .msg text verbatim first, then Header and Time, each once, after 80 '='."""
    schema = message_schema('sensor_msgs/msg/JointState')
    own = (Path(sys.prefix) / 'share/sensor_msgs/msg/JointState.msg').read_text()
    assert schema.text.startswith(own)
    assert schema.text.count(f'\n{SEPARATOR}\nMSG: std_msgs/Header\n') == 1
    assert schema.text.count(f'\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n') == 1
    assert _msg_lines(schema.text) == ['std_msgs/Header', 'builtin_interfaces/Time']
    assert len(SEPARATOR) == 80 and set(SEPARATOR) == {'='}
    assert schema.header_first


def test_wrench_stamped_schema_lists_each_dependency_once_in_rosbag2_order():
    """WrenchStamped: Wrench and Vector3 once each; rosbag2's order (sorted, depth first)."""
    schema = message_schema('geometry_msgs/msg/WrenchStamped')
    assert _msg_lines(schema.text) == ['geometry_msgs/Wrench', 'geometry_msgs/Vector3',
                                       'std_msgs/Header', 'builtin_interfaces/Time']
    assert schema.header_first
    assert not message_schema('std_msgs/msg/Float64MultiArray').header_first
    assert _msg_lines(message_schema('std_msgs/msg/Float64MultiArray').text) == [
        'std_msgs/MultiArrayLayout', 'std_msgs/MultiArrayDimension']
    assert _msg_lines(message_schema('std_msgs/msg/Bool').text) == []


@pytest.mark.parametrize('type_name', sorted(set(TOPICS.values()) | {
    'diagnostic_msgs/msg/DiagnosticArray', 'rosgraph_msgs/msg/Clock', 'rcl_interfaces/msg/Log',
    'rcl_interfaces/msg/ParameterEvent'}))
def test_schema_defines_exactly_the_jazzy_type_for_both_readers(type_name):
    """Both readers parse the schema, and rosbags computes the type's Jazzy RIHS01 hash from it."""
    text = message_schema(type_name).text
    assert type_name in generate_dynamic(type_name, text)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == JAZZY.hash_rihs01(type_name)


DEMO_OUTER = '''# Outer: every .msg feature. A comment naming a type: Ghost ghost
int32 LIMIT=3
string GREETING = "a=b # not a comment"
std_msgs/Header header
Inner[] inners           # unqualified: same package
demo_msgs/Inner[2] pair
demo_msgs/Leaf[<=2] bounded
string<=10 short_name
string<=5[<=3] short_names
float64[4] values
uint8 level 7
builtin_interfaces/Duration timeout
'''
DEMO_INNER = 'Leaf leaf\nint16[] samples\n'
DEMO_LEAF = '# a leaf\nfloat32 v\n'


@pytest.fixture
def demo_share(tmp_path) -> Path:
    """A share folder with a demo_msgs package of three nested messages."""
    folder = tmp_path / 'share' / 'demo_msgs' / 'msg'
    folder.mkdir(parents=True)
    (folder / 'Outer.msg').write_text(DEMO_OUTER)
    (folder / 'Inner.msg').write_text(DEMO_INNER)
    (folder / 'Leaf.msg').write_text(DEMO_LEAF)
    return tmp_path / 'share'


def test_schema_of_constants_arrays_bounds_and_same_package_types(demo_share):
    """Constants, fixed/bounded arrays, bounded strings and unqualified names resolve right."""
    builder = SchemaBuilder([demo_share])
    schema = builder.schema('demo_msgs/msg/Outer')
    assert schema.text.startswith(DEMO_OUTER)
    assert list(schema.dependencies) == [
        'builtin_interfaces/Duration', 'demo_msgs/Inner', 'demo_msgs/Leaf', 'std_msgs/Header',
        'builtin_interfaces/Time']
    assert _msg_lines(schema.text) == list(schema.dependencies)
    assert schema.header_first  # the constants before it are not fields
    assert builder.dependencies('demo_msgs/Inner') == ['demo_msgs/Leaf']
    # A bare Header means std_msgs/Header, whatever the package.
    (demo_share / 'demo_msgs/msg/Bare.msg').write_text('Header header\nint8 x\n')
    assert builder.dependencies('demo_msgs/msg/Bare') == ['std_msgs/Header']
    assert builder.schema('demo_msgs/msg/Bare').header_first
    assert not builder.schema('demo_msgs/msg/Inner').header_first


def test_both_readers_interpret_the_demo_schema_identically(demo_share):
    """A message serialized by rosbags (from our text) decodes with mcap_ros2 (from our text)."""
    text = SchemaBuilder([demo_share]).schema('demo_msgs/msg/Outer').text
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, 'demo_msgs/msg/Outer'))
    t = store.types
    leaf = t['demo_msgs/msg/Leaf']
    inner = t['demo_msgs/msg/Inner']
    msg = t['demo_msgs/msg/Outer'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=3, nanosec=4),
                                        frame_id='f'),
        inners=[inner(leaf=leaf(v=1.5), samples=np.array([1, -2], dtype=np.int16))],
        pair=[inner(leaf=leaf(v=2.5), samples=np.array([], dtype=np.int16)),
              inner(leaf=leaf(v=3.5), samples=np.array([7], dtype=np.int16))],
        bounded=[leaf(v=4.5)], short_name='abc', short_names=['x', 'yz'],
        values=np.array([1.0, 2.0, 3.0, 4.0]), level=9,
        timeout=t['builtin_interfaces/msg/Duration'](sec=5, nanosec=6))
    assert t['demo_msgs/msg/Outer'].LIMIT == 3
    data = bytes(store.serialize_cdr(msg, 'demo_msgs/msg/Outer'))
    decoded = generate_dynamic('demo_msgs/msg/Outer', text)['demo_msgs/msg/Outer'](data)
    assert (decoded.header.stamp.sec, decoded.header.frame_id) == (3, 'f')
    assert [x.leaf.v for x in decoded.inners + decoded.pair] == [1.5, 2.5, 3.5]
    assert list(decoded.inners[0].samples) == [1, -2] and list(decoded.pair[1].samples) == [7]
    assert decoded.bounded[0].v == 4.5 and decoded.short_names == ['x', 'yz']
    assert list(decoded.values) == [1.0, 2.0, 3.0, 4.0] and decoded.level == 9
    assert (decoded.timeout.sec, decoded.timeout.nanosec) == (5, 6)
    assert header_stamp_ns(data) == 3_000_000_004


def test_schema_errors_name_the_type(demo_share):
    """A malformed name, a missing type and a recursive definition raise SchemaError."""
    builder = SchemaBuilder([demo_share])
    with pytest.raises(SchemaError, match='not/a/valid/name'):
        builder.schema('not/a/valid/name')
    with pytest.raises(SchemaError, match='demo_msgs/msg/Missing'):
        builder.schema('demo_msgs/msg/Missing')
    (demo_share / 'demo_msgs/msg/Loop.msg').write_text('Loop2 next\n')
    (demo_share / 'demo_msgs/msg/Loop2.msg').write_text('Loop next\n')
    with pytest.raises(SchemaError, match='recursive'):
        builder.schema('demo_msgs/msg/Loop')
    assert issubclass(SchemaError, AlmegaFtoError)


# -- writer ------------------------------------------------------------------------------------

def test_header_stamp_is_read_from_cdr_bytes_of_either_byte_order():
    """The stamp is the first 8 bytes after the encapsulation header; other payloads give None."""
    data = cdr('/joint_states', 5)
    assert header_stamp_ns(data) == expected_stamp_ns('/joint_states', 5)
    big = bytes([0, 0, 0, 0]) + (7).to_bytes(4, 'big') + (9).to_bytes(4, 'big')
    assert header_stamp_ns(big) == 7_000_000_009
    assert header_stamp_ns(b'\x00\x01\x00\x00\x01') is None  # too short
    assert header_stamp_ns(bytes([0, 0x09, 0, 0]) + bytes(12)) is None  # delimited XCDR2
    negative = bytes([0, 1, 0, 0]) + (-1).to_bytes(4, 'little', signed=True) + bytes(4)
    assert header_stamp_ns(negative) is None


def test_offered_qos_yaml_is_rosbag2s_list_of_profiles():
    """The YAML is a list of mappings with rmw policy names and {sec, nsec} durations."""
    text = offered_qos_yaml([OfferedQos(history='keep_last', depth=10),
                             OfferedQos(reliability='best_effort', durability='transient_local',
                                        deadline_ns=1_500_000_000)])
    loaded = yaml.safe_load(text)
    assert loaded[0] == {
        'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
        'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}
    assert loaded[1]['deadline'] == {'sec': 1, 'nsec': 500_000_000}
    parsed = parse_qos(text)  # rosbags' parser of rosbag2 metadata
    assert [q.reliability.name for q in parsed] == ['RELIABLE', 'BEST_EFFORT']
    assert parsed[1].durability.name == 'TRANSIENT_LOCAL'
    assert offered_qos_yaml([]) == '[]'
    with pytest.raises(ParameterError, match='reliability'):
        OfferedQos(reliability='sometimes')
    assert DURATION_INFINITE_NS == 9223372036 * 10 ** 9 + 854775807


def test_written_bag_has_rosbag2_layout(tmp_path):
    """Profile ros2, ros2msg schemas, cdr channels with QoS metadata, zstd chunks, statistics."""
    path = tmp_path / 'layout.mcap'
    write_test_bag(path, 50, chunk_size=2048, metadata={'scenario': 'step', 'K1': '2.5'})
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    stats = summary.statistics
    assert stats.message_count == 200 and stats.channel_count == 4 and stats.schema_count == 4
    assert set(stats.channel_message_counts.values()) == {50}
    assert stats.chunk_count == len(summary.chunk_indexes) >= 5
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert all(c.message_index_length > 0 for c in summary.chunk_indexes)
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {s.name for s in summary.schemas.values()} == set(TOPICS.values())
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['depth'] == 100
        assert channel.metadata['topic_type_hash'] == JAZZY.hash_rihs01(TOPICS[channel.topic])
    assert metadata == {'almega_fto_ros': {'scenario': 'step', 'K1': '2.5'}}
    assert read_metadata(path) == metadata


def test_every_reader_decodes_every_value_and_publish_time_is_the_stamp(tmp_path):
    """All three readers return the written values; publish_time = header.stamp when stamped."""
    path = tmp_path / 'values.mcap'
    log_times = write_test_bag(path, 40, chunk_size=4096)
    want = {topic: [expected(topic, i) for i in range(40)] for topic in TOPICS}
    for name, got in read_with_all_readers(path).items():
        assert got == want, name
    counters = {topic: 0 for topic in TOPICS}
    for m in read_bag(path):
        i = counters[m.topic]
        counters[m.topic] += 1
        assert m.log_time_ns == log_times[m.topic][i]
        stamp = expected_stamp_ns(m.topic, i)
        assert m.publish_time_ns == (stamp if stamp is not None else m.log_time_ns - 10)


def test_writer_refuses_to_overwrite(tmp_path):
    """An existing file is refused (ParameterError naming the path) unless overwrite=True."""
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'precious')
    with pytest.raises(ParameterError) as info:
        BagWriter(path)
    assert info.value.name == 'path' and str(path) in str(info.value)
    assert path.read_bytes() == b'precious'
    with pytest.raises(ParameterError):
        BagWriter(tmp_path)  # a directory
    BagWriter(path, overwrite=True).close()
    assert BagReader(path).scan().complete


def test_chunks_are_cut_by_size_and_by_age(tmp_path):
    """A chunk is written at chunk_size bytes, and once its oldest message is too old."""
    now = [0.0]
    writer = BagWriter(tmp_path / 'age.mcap', chunk_size=10 ** 6, max_chunk_interval=1.0,
                       clock=lambda: now[0])
    channel = writer.add_topic('/fto_observer/collision', 'std_msgs/msg/Bool')
    writer.write_channel(channel, cdr('/fto_observer/collision', 0), 1)
    now[0] = 0.9
    assert not writer.flush_if_due() and writer.chunk_count == 0
    now[0] = 1.0
    assert writer.flush_if_due() and writer.chunk_count == 1
    assert not writer.flush_if_due()
    writer.write_channel(channel, cdr('/fto_observer/collision', 1), 2)
    now[0] = 2.5  # the next write finds the chunk old enough
    writer.write_channel(channel, cdr('/fto_observer/collision', 2), 3)
    assert writer.chunk_count == 2
    writer.close()
    assert writer.chunk_count == 2 and BagReader(tmp_path / 'age.mcap').scan().chunks == 2
    small = BagWriter(tmp_path / 'size.mcap', chunk_size=100)
    channel = small.add_topic('/fto_observer/collision', 'std_msgs/msg/Bool')
    for i in range(10):  # 36 bytes per record: a chunk every 3 messages
        small.write_channel(channel, cdr('/fto_observer/collision', i), i)
    assert small.chunk_count == 3
    small.close()
    assert small.chunk_count == 4 and small.topic_counts() == {'/fto_observer/collision': 10}


# -- reader ------------------------------------------------------------------------------------

def test_truncated_bag_yields_every_message_of_every_complete_chunk(tmp_path):
    """Cut anywhere, read_bag returns exactly the messages of the chunks that end before the cut.

    The reference (which chunks are complete, how many messages each holds) comes from the
    summary, read by mcap's seeking reader on the intact file.
    """
    path = tmp_path / 'whole.mcap'
    write_test_bag(path, 60, chunk_size=3000)
    data = path.read_bytes()
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    per_chunk = []
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        for chunk in chunks:
            per_chunk.append(sum(1 for _ in reader.iter_messages(
                log_time_order=False, starting_at=chunk.message_start_time,
                ending_at=chunk.message_end_time)))  # log times are unique and increasing
    assert sum(per_chunk) == 240
    cuts = [chunks[2].chunk_start_offset + 5, chunks[3].chunk_start_offset,
            chunks[4].chunk_start_offset + chunks[4].chunk_length + 1, len(data) - 3]
    for cut in cuts:
        part = tmp_path / f'cut_{cut}.mcap'
        part.write_bytes(data[:cut])
        complete = [i for i, c in enumerate(chunks) if c.chunk_start_offset + c.chunk_length
                    <= cut]
        stats = ReadStats()
        messages = list(read_bag(part, stats=stats))
        assert len(messages) == sum(per_chunk[i] for i in complete)
        assert stats.chunks == len(complete) and not stats.complete and stats.error
        assert stats.metadata == {'almega_fto_ros': {}}
        by_topic: Dict[str, list] = {}
        for m in messages:
            by_topic.setdefault(m.topic, []).append(reduce(m.topic, m.msg))
        for topic, values in by_topic.items():  # each topic: a prefix of what was written
            assert values == [expected(topic, i) for i in range(len(values))]


def test_bag_of_an_unclosed_writer_is_readable(tmp_path):
    """While the writer is still open (as when it is killed), flushed chunks are readable."""
    writer = BagWriter(tmp_path / 'open.mcap', chunk_size=500)
    channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(30):
        writer.write_channel(channel, cdr('/joint_states', i), i + 1)
    stats = ReadStats()
    got = [reduce(m.topic, m.msg) for m in read_bag(tmp_path / 'open.mcap', stats=stats)]
    assert writer.chunk_count >= 3 and stats.chunks == writer.chunk_count
    assert got == [expected('/joint_states', i) for i in range(len(got))] and len(got) > 20
    writer.close()


def test_non_bag_files_raise_bag_error(tmp_path):
    """Random bytes, a text file, an empty file and a missing path raise BagError."""
    rng = np.random.default_rng(0)
    files = {'random.mcap': rng.bytes(5000), 'text.mcap': b'not a bag\n' * 20, 'empty.mcap': b''}
    for name, content in files.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(BagError, match='not an MCAP bag'):
            list(read_bag(tmp_path / name))
    with pytest.raises(BagError):
        list(read_bag(tmp_path / 'missing.mcap'))
    assert issubclass(BagError, AlmegaFtoError)


def test_undecodable_payload_raises_bag_error_naming_the_topic(tmp_path):
    """A payload that does not match its schema gives a BagError naming the topic."""
    path = tmp_path / 'bad.mcap'
    with BagWriter(path) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.write('/joint_states', b'\x00\x01\x00\x00\x01', 1)
    with pytest.raises(BagError, match='/joint_states'):
        list(read_bag(path))


# -- the node ------------------------------------------------------------------------------------

def ros_env(domain: int) -> Dict[str, str]:
    """Return the environment of a ROS subprocess of one test: own domain, localhost only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1',
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [env.get('PYTHONPATH')]
                                                         if p]))
    env.pop('ROS_STATIC_PEERS', None)
    return env


def start_recorder(env: Dict[str, str], output: Path, *params: str) -> subprocess.Popen:
    """Start the recorder node as a subprocess (stdout/stderr piped)."""
    args = [sys.executable, '-m', 'almega_fto_ros.nodes.recorder_node', '--ros-args',
            '-p', f'output:={output}']
    for param in params:
        args += ['-p', param]
    return subprocess.Popen(args, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def start_publisher(env: Dict[str, str], *args: str) -> subprocess.Popen:
    """Start this file as the test publisher (stdout piped, line by line)."""
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), 'publish', *args],
                            env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, bufsize=1)


def wait_line(process: subprocess.Popen, prefix: str, timeout: float) -> str:
    """Return the first stdout line of ``process`` starting with ``prefix``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if line.startswith(prefix):
            return line.strip()
        if not line and process.poll() is not None:
            break
    raise AssertionError(f'no {prefix!r} line from {process.args[:3]} (rc {process.poll()}): '
                         f'{process.stderr.read() if process.poll() is not None else ""}')


def kill_all(*processes: Optional[subprocess.Popen]) -> None:
    """Kill every process that is still running and reap it."""
    for process in processes:
        if process is not None and process.poll() is None:
            process.kill()
        if process is not None:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass


def wait_recorded(path: Path, count: int, timeout: float) -> int:
    """Poll the live bag until its flushed chunks hold ``count`` messages of the project topics.

    Returns:
        The last count seen.
    """
    deadline = time.monotonic() + timeout
    got = 0
    while time.monotonic() < deadline:
        if path.exists():
            try:
                counts = count_messages(path)
                got = sum(counts.get(topic, 0) for topic in TOPICS)
            except BagError:
                got = 0
            if got >= count:
                return got
        time.sleep(0.1)
    return got


def test_recorder_records_every_message_and_every_reader_decodes_them(tmp_path):
    """Zero loss end to end: the four project topics, published after matching, SIGINT, 3 readers.

    Checks the count and every field value per topic with read_bag, mcap_ros2 and rosbags,
    the rosbag2 layout (profile, encodings, QoS metadata with the publisher's QoS, type hash
    consistent with the schema, statistics, zstd), publish_time = header.stamp, the per-topic
    counts the recorder prints, and the metadata record.
    """
    count, rate = 300, 200.0
    env = ros_env(next(_DOMAINS))
    path = tmp_path / 'run.mcap'
    recorder = publisher = None
    try:
        publisher = start_publisher(env, '--count', str(count), '--rate', str(rate))
        recorder = start_recorder(env, path, 'max_chunk_interval:=0.2', 'discovery_period:=0.2',
                                  "metadata:=['scenario=unit_test', 'collision_time=1.5']")
        wait_line(publisher, 'MATCHED', 30)
        assert wait_line(publisher, 'DONE', 30) == f'DONE {count}'
        assert wait_recorded(path, 4 * count, 15) == 4 * count
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=15)
        assert recorder.returncode == 0, err
    finally:
        kill_all(publisher, recorder)
    printed = dict(line.rsplit(': ', 1) for line in out.splitlines() if line.startswith('/'))
    assert {topic: int(printed[topic]) for topic in TOPICS} == {topic: count for topic in TOPICS}

    want = {topic: [expected(topic, i) for i in range(count)] for topic in TOPICS}
    results = read_with_all_readers(path)
    for name, got in results.items():
        assert {t: got.get(t) for t in TOPICS} == want, name
        assert got == results['read_bag'], name  # /rosout and /parameter_events too
    assert ('mcap_recorder', f'recording every topic to {path}') in results['read_bag']['/rosout']
    index = {topic: 0 for topic in TOPICS}
    for m in read_bag(path, topics=list(TOPICS)):
        stamp = expected_stamp_ns(m.topic, index[m.topic])
        index[m.topic] += 1
        if stamp is not None:
            assert m.publish_time_ns == stamp
        else:  # unstamped: the DDS source timestamp, shortly before reception
            assert 0 <= m.log_time_ns - m.publish_time_ns < 5_000_000_000

    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata['almega_fto_ros'] == {'scenario': 'unit_test', 'collision_time': '1.5'}
    channels = {c.topic: c for c in summary.channels.values()}
    assert summary.statistics.message_count >= 4 * count
    for topic, type_name in TOPICS.items():
        channel = channels[topic]
        assert channel.message_encoding == 'cdr'
        assert summary.schemas[channel.schema_id].encoding == 'ros2msg'
        assert summary.schemas[channel.schema_id].name == type_name
        assert summary.statistics.channel_message_counts[channel.id] == count
        offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert len(offered) == 1 and offered[0]['reliability'] == 'reliable'
        assert offered[0]['durability'] == 'volatile'
        # The hash rclpy reports for the type is the one rosbags computes from our schema.
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(summary.schemas[channel.schema_id].data.decode(),
                                          type_name))
        assert channel.metadata['topic_type_hash'] == store.hash_rihs01(type_name)
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}


def test_recorder_killed_with_sigkill_leaves_every_completed_chunk_readable(tmp_path):
    """SIGKILL mid-run: read_bag recovers every message of every chunk completed before the kill.

    The recorder writes a chunk at least every max_chunk_interval = 0.2 s (flush timer 0.05 s),
    so every message received more than 0.25 s before the kill is in a completed chunk. The
    publisher sends 100 messages per topic, pauses 3 s (>> 0.25 s: the test sees those 400
    flushed), then sends more; once some of those are flushed too the recorder is killed
    (others still in its open chunk): at least the first 400 messages must be recovered,
    each topic's messages must be an exact prefix of what was published, and at least 2
    chunks.
    """
    first, total, rate = 100, 400, 100.0
    env = ros_env(next(_DOMAINS))
    path = tmp_path / 'killed.mcap'
    recorder = publisher = None
    try:
        publisher = start_publisher(env, '--count', str(total), '--rate', str(rate),
                                    '--pause-after', str(first), '--pause', '3.0')
        recorder = start_recorder(env, path, 'max_chunk_interval:=0.2', 'chunk_size:=4096',
                                  'discovery_period:=0.2', f"topics:=[{', '.join(TOPICS)}]")
        wait_line(publisher, 'MATCHED', 30)
        wait_line(publisher, 'PAUSE', 30)
        assert wait_recorded(path, 4 * first, 15) == 4 * first  # flushed during the pause
        flushed = BagReader(path).scan()
        assert flushed.chunks >= 2 and flushed.messages == 4 * first
        wait_line(publisher, 'RESUME', 10)
        # some of the next messages in a completed chunk, the newest not yet
        assert wait_recorded(path, 4 * first + 40, 15) >= 4 * first + 40
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
        assert recorder.returncode == -signal.SIGKILL
    finally:
        kill_all(publisher, recorder)
    stats = ReadStats()
    by_topic: Dict[str, list] = {}
    for m in read_bag(path, stats=stats):
        by_topic.setdefault(m.topic, []).append(reduce(m.topic, m.msg))
    assert not stats.complete and stats.chunks >= 2
    assert stats.messages >= 4 * first
    assert stats.metadata == {'almega_fto_ros': {}}
    for topic in TOPICS:
        values = by_topic[topic]
        assert first <= len(values) < total
        assert values == [expected(topic, i) for i in range(len(values))]


def test_recorder_sigterm_finishes_the_file_and_bad_setups_are_refused(tmp_path):
    """SIGTERM: exit 0 and a complete bag. Existing output or out-of-range parameter: exit 2.

    Three recorders at once: one stopped with SIGTERM once it has recorded its own /rosout
    message (a topic of ``topics`` that never appears is listed with count 0), one given an
    existing output without ``overwrite`` (the file is left untouched), one a chunk size
    below the minimum (no file is created).
    """
    env = ros_env(next(_DOMAINS))
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'precious')
    stopped = tmp_path / 'sigterm.mcap'
    processes = []
    try:
        processes.append(start_recorder(env, stopped, 'max_chunk_interval:=0.1',
                                        'topics:=[/rosout, /never]'))
        processes.append(start_recorder(env, path))
        processes.append(start_recorder(env, tmp_path / 'new.mcap', 'chunk_size:=10'))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                stopped.exists() and count_messages(stopped).get('/rosout')):
            time.sleep(0.1)
        processes[0].send_signal(signal.SIGTERM)
        (out_stopped, err_stopped), (_, err_exists), (_, err_range) = (
            p.communicate(timeout=30) for p in processes)
    finally:
        kill_all(*processes)
    assert processes[0].returncode == 0, err_stopped
    assert '/never: 0' in out_stopped.splitlines()
    stats = BagReader(stopped).scan()
    assert stats.complete and stats.statistics.message_count == stats.messages >= 1
    assert processes[1].returncode == 2 and str(path) in err_exists and 'overwrite' in err_exists
    assert path.read_bytes() == b'precious'
    assert processes[2].returncode == 2 and 'chunk_size' in err_range
    assert not (tmp_path / 'new.mcap').exists()


# -- the test publisher and the benchmark (this file run as a script) ------------------------

def _rclpy_message(topic: str, i: int):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
    values = expected(topic, i)
    if topic == '/joint_states':
        msg = JointState()
        (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id, names,
         msg.position, msg.velocity, msg.effort) = values
        msg.name = list(names)
        return msg
    if topic == '/effort_controller/commands':
        msg = Float64MultiArray()
        dims, msg.layout.data_offset, data = values
        msg.layout.dim = [MultiArrayDimension(label=a, size=b, stride=c) for a, b, c in dims]
        msg.data = list(data)
        return msg
    if topic == '/fto_observer/external_wrench':
        msg = WrenchStamped()
        sec, nsec, msg.header.frame_id, force, torque = values
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        w = msg.wrench
        (w.force.x, w.force.y, w.force.z), (w.torque.x, w.torque.y, w.torque.z) = force, torque
        return msg
    return Bool(data=values[0])


def _publisher_main(args) -> int:
    """Publish ``--count`` messages per topic at ``--rate`` [Hz] once the recorder matched."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray
    classes = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Bool': Bool,
               'std_msgs/msg/Float64MultiArray': Float64MultiArray,
               'geometry_msgs/msg/WrenchStamped': WrenchStamped}
    rclpy.init()
    node = Node('recording_test_publisher')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                     reliability=ReliabilityPolicy.RELIABLE)
    publishers = {t: node.create_publisher(classes[n], t, qos) for t, n in TOPICS.items()}
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() < 1 for p in publishers.values()):
        if time.monotonic() > deadline:
            print('NO_MATCH', flush=True)
            return 3
        time.sleep(0.02)
    print('MATCHED', flush=True)
    start = time.monotonic()
    offset = 0.0
    for i in range(args.count):
        for topic, publisher in publishers.items():
            publisher.publish(_rclpy_message(topic, i))
        if args.pause_after and i + 1 == args.pause_after:
            print(f'PAUSE {i + 1}', flush=True)
            time.sleep(args.pause)
            offset += args.pause
            print('RESUME', flush=True)
        delay = start + offset + (i + 1) / args.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - start - offset
    for publisher in publishers.values():
        publisher.wait_for_all_acked(Duration(seconds=5))
    print(f'DONE {args.count}', flush=True)
    print(f'RATE {args.count / elapsed:.1f}', flush=True)
    time.sleep(args.linger)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _cpu_seconds(pid: int) -> float:
    """Return the user+system CPU time [s] of a running process (Linux /proc)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _bench_main(args) -> int:
    """Record ``--seconds`` of the four topics at ``--rate`` [Hz each]; report loss and CPU."""
    import tempfile
    folder = Path(tempfile.mkdtemp(prefix='recording_bench_'))
    path = folder / 'bench.mcap'
    env = ros_env(_DOMAIN_BASE + 3)
    count = int(args.rate * args.seconds)
    recorder = publisher = None
    try:
        recorder = start_recorder(env, path, 'discovery_period:=0.2')
        publisher = start_publisher(env, '--count', str(count), '--rate', str(args.rate),
                                    '--linger', '1.0')
        wait_line(publisher, 'MATCHED', 30)
        cpu0 = _cpu_seconds(recorder.pid)
        wall0 = time.monotonic()
        wait_line(publisher, 'DONE', 30 + args.seconds * 3)
        achieved = wait_line(publisher, 'RATE', 5)
        wait_recorded(path, 4 * count, 10)  # written (flushed), or what the recorder lost
        cpu = _cpu_seconds(recorder.pid) - cpu0
        wall = time.monotonic() - wall0
        recorder.send_signal(signal.SIGINT)
        out, _ = recorder.communicate(timeout=30)
    finally:
        kill_all(publisher, recorder)
    recorded = {t: c for t, c in (line.rsplit(': ', 1) for line in out.splitlines()
                                  if line.startswith('/')) if t in TOPICS}
    received = sum(int(c) for c in recorded.values())
    print(f'rate {args.rate:.0f} Hz x 4 topics for {args.seconds} s ({achieved}): '
          f'published {4 * count}, recorded {received} ({received / (4 * count):.2%}); '
          f'recorder CPU {cpu:.2f} s in {wall:.2f} s = {cpu / wall:.0%} of a core, '
          f'{1e6 * cpu / max(received, 1):.0f} us per message; bag {path.stat().st_size} B')
    shutil.rmtree(folder)
    return 0 if received == 4 * count else 1


def _script_main(argv: List[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    commands = parser.add_subparsers(dest='command', required=True)
    pub = commands.add_parser('publish')
    pub.add_argument('--count', type=int, required=True)
    pub.add_argument('--rate', type=float, required=True)
    pub.add_argument('--pause-after', type=int, default=0)
    pub.add_argument('--pause', type=float, default=0.0)
    pub.add_argument('--depth', type=int, default=100)
    pub.add_argument('--linger', type=float, default=0.5)
    bench = commands.add_parser('bench')
    bench.add_argument('--rate', type=float, default=500.0)
    bench.add_argument('--seconds', type=float, default=5.0)
    args = parser.parse_args(argv)
    return _publisher_main(args) if args.command == 'publish' else _bench_main(args)


if __name__ == '__main__':
    sys.exit(_script_main(sys.argv[1:]))
