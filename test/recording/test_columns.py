"""The compiled bag read equals the Python reader on every field (recording/columns.py).

Each bag is read twice, by the kernel's chunk walk and CDR decode and by the Python reference
(``ALMEGA_FTO_KERNEL=python``), through the functions the tools call:
:func:`read_columns` (every column of every layout), :func:`read_joint_stream` (replay,
calibrate, tune, identify) and :func:`read_contents` (report). The bags: our run bag (states,
ground truth, estimates, flags), a rosbag2 directory written by rosbags (both byte orders, a
frame id, a gripper joint, no velocity), and bags with drops, restarts (stamps going back),
joint-name orders that change mid-bag, positional and malformed messages, channels that
appear mid-file, a truncated and a damaged copy.
"""

import os
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer as McapWriter
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording import (BagWriter, JointMap, message_schema, read_joint_stream,
                                      write_run_bag)
from almega_fto_ros.recording.cdr import BOOL, FLOAT64_MULTI_ARRAY, JOINT_STATE
from almega_fto_ros.recording.columns import read_columns
from almega_fto_ros.recording.contents import read_contents
from almega_fto_ros.recording.samples import SKIP_MALFORMED
from almega_fto_ros.recording.messages import (bag_files, COLLISION, ESTIMATES, iter_messages,
                                               STATES, TRUTH)
from almega_fto_ros.recording.reader import BagError, ReadStats
from almega_fto_ros.recording.run_bag import float64_multi_array_cdr, joint_state_cdr

NS = 1_000_000_000
JAZZY = get_typestore(Stores.ROS2_JAZZY)
JOINTS = ['joint_1', 'joint_2', 'joint_3']
COMMANDS = '/effort_controller/commands'
#: Set by ``scripts/test.sh --ci``: a kernel that is not built fails these tests.
needs_kernel = pytest.mark.skipif(not kernel.available()
                                  and not os.environ.get('ALMEGA_FTO_REQUIRE_KERNEL'),
                                  reason=kernel.describe())
pytestmark = needs_kernel


def both(monkeypatch, read, *args, **kwargs):
    """Return ``(compiled, reference)`` results of ``read`` (or the exceptions they raise)."""
    out = []
    for env in (None, 'python'):
        if env is None:
            monkeypatch.delenv(kernel.ENV, raising=False)
            assert kernel.available()
        else:
            monkeypatch.setenv(kernel.ENV, env)
        try:
            out.append(read(*args, **kwargs))
        except BagError as exc:     # SampleError too: both must raise the same
            out.append(exc)
    monkeypatch.delenv(kernel.ENV, raising=False)
    return out


def assert_same(a, b, where='') -> None:
    """Equal values, arrays equal to the bit (NaN where NaN, the same dtype), dicts equal
    with their keys in the same order."""
    if isinstance(a, BaseException):
        assert type(a) is type(b) and str(a) == str(b), (where, a, b)
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (where, list(a), list(b))
        for key in a:
            assert_same(a[key], b[key], f'{where}[{key!r}]')
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), (where, a, b)
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f'{where}[{i}]')
    elif hasattr(a, '__dataclass_fields__'):
        assert type(a) is type(b), where
        for name in a.__dataclass_fields__:
            assert_same(getattr(a, name), getattr(b, name), f'{where}.{name}')
    else:
        assert a == b, (where, a, b)


def assert_reads_equal(monkeypatch, bag, topics, expected, **stream_kwargs):
    """The columns, the joint stream and the report's contents: compiled == reference."""
    files = bag_files(bag)
    compiled, reference = both(monkeypatch, read_columns, files, topics, None, expected)
    assert_same(compiled, reference, 'read_columns')
    compiled, reference = both(monkeypatch, read_joint_stream, bag, progress=False,
                               **stream_kwargs)
    assert_same(compiled, reference, 'read_joint_stream')
    compiled, reference = both(monkeypatch, read_contents, files)
    for r in (compiled, reference):
        if not isinstance(r, BaseException):
            r.seconds = 0.0
    assert_same(compiled, reference, 'read_contents')
    return compiled


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory):
    """The offline paper_table1 run, 0.3 s at 1 kHz, as our recorder's bag."""
    scenario = load_scenario('paper_table1')
    result = run_closed_loop(scenario, duration=0.3)
    return write_run_bag(result, tmp_path_factory.mktemp('run') / 'run.mcap', scenario)


def test_our_run_bag(monkeypatch, run_bag):
    """Our bag: states, truth, estimates and flags read alike by both paths."""
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE, ESTIMATES: JOINT_STATE,
                COLLISION: BOOL}
    contents = assert_reads_equal(monkeypatch, run_bag, list(expected), expected)
    assert len(contents.states) == len(contents.truth) == 301 and contents.flags


def rosbags_state(stamp_ns, names, position, velocity, effort, frame_id=''):
    """A sensor_msgs/JointState of rosbags' Jazzy types."""
    T = JAZZY.types
    sec, nanosec = divmod(int(stamp_ns), NS)
    return T['sensor_msgs/msg/JointState'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=sec, nanosec=nanosec), frame_id=frame_id),
        name=list(names), position=np.asarray(position, float),
        velocity=np.asarray(velocity, float), effort=np.asarray(effort, float))


def test_a_rosbag2_directory_written_by_rosbags(monkeypatch, tmp_path):
    """rosbags' rosbag2 directory (MCAP storage): a gripper joint first, the arm reversed,
    no velocity, a frame id, every third message big-endian, a ground-truth topic."""
    directory = tmp_path / 'rosbag2'
    names = ['gripper', 'joint_3', 'joint_2', 'joint_1']
    rng = np.random.default_rng(3)
    with Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        states = writer.add_connection(STATES, JOINT_STATE, typestore=JAZZY)
        truth = writer.add_connection(TRUTH, JOINT_STATE, typestore=JAZZY)
        for k in range(120):
            stamp = 1_700_000_000 * NS + k * 2_000_000
            msg = rosbags_state(stamp, names, rng.normal(size=4), [], rng.normal(size=4),
                                frame_id='base_link')
            data = JAZZY.serialize_cdr(msg, JOINT_STATE, little_endian=k % 3 != 0)
            writer.write(states, stamp + 500, bytes(data))
            tau = rosbags_state(stamp, JOINTS, [], [], rng.normal(size=3))
            writer.write(truth, stamp + 600, bytes(JAZZY.serialize_cdr(tau, JOINT_STATE)))
    contents = assert_reads_equal(monkeypatch, directory, [STATES, TRUTH],
                                  {STATES: JOINT_STATE, TRUTH: JOINT_STATE}, joints=JOINTS)
    assert contents.states and not contents.estimates
    compiled = read_joint_stream(directory, joints=JOINTS)
    assert len(compiled) == 120 and not compiled.has_velocity
    assert np.isfinite(compiled.truth).all()


def messy_bag(path: Path) -> Path:
    """States with drops, a restart (stamps back to 0), repeats, name orders that change
    (and change back), a gripper, positional messages, missing and duplicated joints, wrong
    lengths, NaN, big-endian payloads; a truth topic with repeats and its own
    name orders, and commands; small chunks, the truth's channel added mid-file."""
    rng = np.random.default_rng(7)
    orders = [JOINTS, JOINTS[::-1], ['gripper'] + JOINTS, ['joint_2', 'joint_1', 'joint_3']]
    with BagWriter(path, chunk_size=3000, clock=lambda: 0.0) as writer:
        writer.add_topic(STATES, JOINT_STATE)
        writer.add_topic(COMMANDS, FLOAT64_MULTI_ARRAY)
        stamp = 0
        for k in range(400):
            stamp = 0 if k == 250 else stamp + (3_000_000 if k % 37 == 0 else 1_000_000)
            if k in (60, 61, 300):
                stamp -= 1_000_000                  # a repeat, then a stamp going back
            names = orders[(k // 25) % len(orders)]
            q, v, e = (rng.normal(size=len(names)) for _ in range(3))
            if k % 50 == 7:
                q[0] = np.nan
            if k % 90 == 11:
                names = []                          # positional
                q, v, e = q[:3], v[:3], e[:3]
            if k % 70 == 13:
                names = JOINTS[:2]                  # a joint missing
                q, v, e = q[:2], v[:2], e[:2]
            if k == 99:
                names = JOINTS + ['joint_1']        # a duplicated name
                q, v, e = (np.append(a[:3], 0.0) for a in (q, v, e))
            data = joint_state_cdr(stamp, names, q, [] if k % 40 == 5 else v,
                                   e[:1] if k == 123 else e)
            if k % 11 == 4:                         # the same message, big-endian
                data = big_endian(data, len(names))
            writer.write(STATES, data, stamp + 100)
            if k == 30:
                writer.add_topic(TRUTH, JOINT_STATE)
            if k > 30 and k % 3:
                order = orders[(k // 17) % 2]
                truth = rng.normal(size=3)
                writer.write(TRUTH, joint_state_cdr(stamp - (1_000_000 if k % 29 == 0 else 0),
                                                    order, [], [], truth[:2] if k % 31 == 0
                                                    else truth), stamp + 200)
            writer.write(COMMANDS, float64_multi_array_cdr(rng.normal(size=3 if k % 45
                                                                      else 2)), stamp + 50)
    return path


def big_endian(data: bytes, name_count: int) -> bytes:
    """The little-endian JointState ``data`` in big-endian CDR (its fields re-encoded)."""
    from almega_fto_ros.recording.cdr import JointStateDecoder
    msg = JointStateDecoder()(data)
    out = rosbags_state(msg.stamp_ns, msg.name, msg.position, msg.velocity, msg.effort)
    encoded = bytes(JAZZY.serialize_cdr(out, JOINT_STATE, little_endian=False))
    assert encoded[1] == 0 and len(msg.name) == name_count
    return encoded


@pytest.mark.parametrize('torque', ['effort', COMMANDS])
def test_drops_restarts_and_changing_name_orders(monkeypatch, tmp_path, torque):
    """The messy bag: both paths equal (columns, stream, contents); the stream's values are
    those the per-message mapping (JointMap.take of each decoded message) gives."""
    bag = messy_bag(tmp_path / 'messy.mcap')
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE, COMMANDS: FLOAT64_MULTI_ARRAY}
    assert_reads_equal(monkeypatch, bag, list(expected), expected, joints=JOINTS,
                       torque=torque)
    stream = read_joint_stream(bag, joints=JOINTS, torque=torque)
    skipped = set(stream.skipped)
    assert {'missing joints', 'duplicate joint names', 'non-finite values', 'repeated stamp',
            'backwards stamp'} <= skipped
    assert ('wrong array lengths' if torque == 'effort' else f'{COMMANDS}: wrong length') \
        in skipped
    assert f'{TRUTH}: repeated stamp' in skipped and f'{TRUTH}: missing joints or wrong length' \
        in skipped
    joints = JointMap(JOINTS)
    by_stamp = {}
    for m in iter_messages(bag, [STATES], ReadStats()):
        q = joints.take(m.value.name, m.value.position)
        if q is not None:
            by_stamp.setdefault(m.value.stamp_ns, []).append(q)
    for stamp, q in zip(stream.stamp_ns.tolist(), stream.q):
        assert any(np.array_equal(q, c) for c in by_stamp[stamp])


def test_truncated_and_damaged_bags(monkeypatch, tmp_path):
    """Cut at 60 % of its bytes, and with bytes overwritten in a middle chunk: both paths
    stop at the same chunk, with the same error, and give the same samples."""
    data = messy_bag(tmp_path / 'messy.mcap').read_bytes()
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE}
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(len(data) * 0.6)])
    contents = assert_reads_equal(monkeypatch, cut, list(expected), expected, joints=JOINTS)
    assert not contents.stats.complete and contents.stats.error
    with open(tmp_path / 'messy.mcap', 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    at = middle.chunk_start_offset + middle.chunk_length - 30   # inside its records
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(data[:at] + bytes(20) + data[at + 20:])
    contents = assert_reads_equal(monkeypatch, damaged, list(expected), expected,
                                  joints=JOINTS)
    assert not contents.stats.complete and contents.stats.error


def test_a_malformed_payload_fails_alike(monkeypatch, tmp_path):
    """A JointState whose effort runs past the payload's end, amid good ones: the kernel
    leaves it to the Python decoders, and both paths set it aside alike (counted as
    ``malformed CDR``), the other four states read."""
    path = tmp_path / 'malformed.mcap'
    with BagWriter(path, clock=lambda: 0.0) as writer:
        writer.add_topic(STATES, JOINT_STATE)
        for k in range(5):
            data = joint_state_cdr(k * 1000, JOINTS, [0.1] * 3, [0.2] * 3, [0.3] * 3)
            writer.write(STATES, data[:-12] if k == 3 else data, k * 1000 + 1)
    compiled, reference = both(monkeypatch, read_joint_stream, path)
    assert list(compiled.stamp_ns) == [0, 1000, 2000, 4000], compiled
    assert compiled.skipped.get(SKIP_MALFORMED) == 1, compiled.skipped
    assert_same(compiled, reference)


def mcap_file(path: Path, topics, messages, **options) -> None:
    """Write ``(topic, payload, log time)`` messages with the mcap library's own writer, the
    channels registered in the order of ``topics``."""
    with open(path, 'wb') as f:
        writer = McapWriter(f, **options)
        writer.start(profile='ros2', library='test')
        ids = {}
        for topic in topics:
            schema = message_schema(JOINT_STATE)
            sid = writer.register_schema(name=schema.name, encoding='ros2msg',
                                         data=schema.text.encode())
            ids[topic] = writer.register_channel(topic=topic, message_encoding='cdr',
                                                 schema_id=sid)
        for topic, data, log in messages:
            writer.add_message(channel_id=ids[topic], log_time=log, data=data,
                               publish_time=log)
        writer.finish()


def test_a_directory_of_files_with_their_own_channel_ids(monkeypatch, tmp_path):
    """Three files of one rosbag2 directory, written by the mcap library: zstd chunks, lz4
    chunks, no chunks; the two topics' channel ids swapped from one file to the next, the
    stamps restarting in the last file."""
    directory = tmp_path / 'split'
    directory.mkdir()
    rng = np.random.default_rng(11)
    options = [{'compression': CompressionType.ZSTD, 'chunk_size': 2000},
               {'compression': CompressionType.LZ4, 'chunk_size': 2000},
               {'use_chunking': False}]
    for i, option in enumerate(options):
        messages = []
        for k in range(60):
            stamp = (0 if i == 2 else i * 60) * 1_000_000 + k * 1_000_000
            names = JOINTS if k % 20 < 10 else JOINTS[::-1]
            messages.append((STATES, joint_state_cdr(stamp, names, *rng.normal(size=(3, 3))),
                             stamp + 10))
            messages.append((TRUTH, joint_state_cdr(stamp, names[::-1], [], [],
                                                    rng.normal(size=3)), stamp + 20))
        topics = [STATES, TRUTH] if i % 2 == 0 else [TRUTH, STATES]
        mcap_file(directory / f'run_{i}.mcap', topics, messages, **option)
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE}
    assert_reads_equal(monkeypatch, directory, list(expected), expected, joints=JOINTS)
    stream = read_joint_stream(directory, joints=JOINTS)
    assert len(stream) == 120
    assert stream.skipped == {'backwards stamp': 60, f'{TRUTH}: repeated stamp': 60}
    assert np.isfinite(stream.truth).all()
