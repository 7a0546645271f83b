"""The MCAP recording without ROS: ros2msg schemas, BagWriter, read_bag (bag_checks.py's
independent readers check every bag)."""

from pathlib import Path
import sys
from typing import Dict, List

from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
import numpy as np
import pytest
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

from almega_fto_ros.errors import AlmegaFtoError, ParameterError
from almega_fto_ros.recording import (BagError, BagReader, BagWriter, header_stamp_ns,
                                      message_schema, OfferedQos, offered_qos_yaml, read_bag,
                                      read_metadata, ReadStats, SchemaBuilder, SchemaError)
from almega_fto_ros.recording.schema import SEPARATOR
from almega_fto_ros.recording.writer import DURATION_INFINITE_NS

from bag_checks import (cdr, expected, expected_stamp_ns, JAZZY, read_with_all_readers, reduce,
                        TOPICS, write_test_bag)

ROOT = Path(__file__).resolve().parents[2]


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
