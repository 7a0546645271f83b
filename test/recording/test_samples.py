"""Tests of :mod:`almega_fto_ros.recording.samples` and :mod:`almega_fto_ros.recording.run_bag`.

An offline run of the paper's Table 1 scenario (1 s, low collision thresholds as in
test_report) is written by ``write_run_bag`` and read back: ``read_joint_stream`` must give
the run's arrays, and ``report`` the metrics that ``evaluate`` computes from the run itself.
Other robots' bags are written by rosbags (a rosbag2 directory, MCAP storage) with joints the
run does not have, in another order, without velocities; malformed samples by ``BagWriter``.

``test_report_prints_the_golden_tables`` compares the report of a synthetic run (no
simulator involved: closed-form series, stamp jitter, dropped samples, a step and a collision
flag) with ``data/report_golden.txt``, which the report before :mod:`.samples` existed
printed on the same bag (commit 4778ff0's ``cli/report.py``). To regenerate it after a
deliberate change of the report's output::

    PYTHONPATH=. python test/recording/test_samples.py golden test/data/report_golden.txt
"""

import io
import json
from pathlib import Path
import sys
from types import SimpleNamespace
from typing import List

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from almega_fto_ros.bench.tools import READ_JOINTS, READ_ROWS, write_long_bag
from almega_fto_ros.cli import report
from almega_fto_ros.core import params as P
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.analysis.evaluation import evaluate, events_from_params
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.errors import ParameterError
from almega_fto_ros.offline.report import run_config
from almega_fto_ros.recording import (BagError, BagWriter, JointStream, message_schema,
                                      parse_time_bound, progress, read_joint_stream, samples,
                                      SampleError, write_run_bag)
from almega_fto_ros.recording.run_bag import (bool_cdr, float64_multi_array_cdr,
                                              joint_state_cdr)
from almega_fto_ros.recording.run_config import METADATA_KEYS

NS = 1_000_000_000
DATA = Path(__file__).resolve().parents[1] / 'data'
GOLDEN = DATA / 'report_golden.txt'
JAZZY = get_typestore(Stores.ROS2_JAZZY)
JOINTS = ['joint_1', 'joint_2', 'joint_3']
THRESHOLDS = {P.OBSERVER: {'collision.contact_threshold': 0.3,
                           'collision.collision_threshold': 0.5}}
COMMANDS = '/effort_controller/commands'


@pytest.fixture(scope='module')
def paper(tmp_path_factory):
    """The offline 1 s paper_table1 run (thresholds low) and its bag."""
    scenario = load_scenario('paper_table1', THRESHOLDS)
    result = run_closed_loop(scenario, duration=1.0)
    bag = write_run_bag(result, tmp_path_factory.mktemp('paper') / 'run.mcap', scenario)
    return scenario, result, bag


def series(result, name: str, fallback: str) -> np.ndarray:
    """The run's optional series, or its fallback (as write_run_bag reads them)."""
    value = getattr(result, name, None)
    return np.asarray(getattr(result, fallback) if value is None else value)


def received_of(result) -> np.ndarray:
    """The run's ``received`` mask (all True when the run has none)."""
    value = getattr(result, 'received', None)
    return np.ones(len(result.t), bool) if value is None else np.asarray(value, bool)


def rosbags_joint_state(stamp_ns: int, names, position, velocity, effort):
    """A sensor_msgs/JointState of rosbags' Jazzy types."""
    T = JAZZY.types
    sec, nanosec = divmod(int(stamp_ns), NS)
    return T['sensor_msgs/msg/JointState'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=sec, nanosec=nanosec), frame_id=''),
        name=list(names), position=np.asarray(position, float),
        velocity=np.asarray(velocity, float), effort=np.asarray(effort, float))


def write_states(path: Path, messages, topic: str = '/joint_states', commands=()) -> Path:
    """Write ``(stamp_ns, names, q, v, effort, log_ns)`` JointStates (and ``(log_ns, data)``
    commands) with BagWriter, log times as given."""
    with BagWriter(path, clock=lambda: 0.0) as writer:
        writer.add_topic(topic, 'sensor_msgs/msg/JointState')
        if commands:
            writer.add_topic(COMMANDS, 'std_msgs/msg/Float64MultiArray')
        events = [(log, 0, joint_state_cdr(stamp, names, q, v, e))
                  for stamp, names, q, v, e, log in messages]
        events += [(log, 1, float64_multi_array_cdr(data, label='')) for log, data in commands]
        for log, kind, data in sorted(events, key=lambda e: (e[0], e[1])):
            writer.write(topic if kind == 0 else COMMANDS, data, log)
    return path


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert '\n' not in text, text
    return text


# -- write_run_bag and read_joint_stream on an offline run -----------------------------------


def test_run_bag_has_the_ros_systems_topics_types_and_metadata(paper):
    """The bag has the five topics with the ROS system's types, one message per sample each,
    increasing log times, header stamps = the sample stamps, and the Metadata record of
    ``bringup --record`` (same keys), whose params rebuild the scenario."""
    scenario, result, bag = paper
    n_samples = result.t.size
    with open(bag, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts = {summary.channels[cid].topic: n
                  for cid, n in summary.statistics.channel_message_counts.items()}
        logs = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert types == {'/joint_states': 'sensor_msgs/msg/JointState',
                     '/almega_sim/true_disturbance': 'sensor_msgs/msg/JointState',
                     '/fto_observer/external_joint_torques': 'sensor_msgs/msg/JointState',
                     '/fto_observer/collision': 'std_msgs/msg/Bool',
                     COMMANDS: 'std_msgs/msg/Float64MultiArray'}
    received = received_of(result)
    assert counts == {t: (n_samples if t == COMMANDS else int(received.sum())) for t in types}
    assert all(b > a for a, b in zip(logs, logs[1:]))
    decoded = 0
    with AnyReader([bag]) as reader:  # rosbags: strict CDR sizes, its own Jazzy definitions
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == '/joint_states' and decoded < 50:
                k = int(round((msg.header.stamp.sec + msg.header.stamp.nanosec / NS) * 1000))
                np.testing.assert_array_equal(msg.position, result.q[k])
                assert list(msg.name) == list(result.joint_names)
            decoded += 1
    assert decoded == sum(counts.values())
    record = meta['almega_fto_ros']
    assert set(record) == set(METADATA_KEYS)
    assert (record['scenario'], record['mode'], float(record['rate_hz']),
            record['observer']) == ('paper_table1', 'offline', 1000.0, result.primary)
    config = run_config(meta, bag)
    assert config.from_metadata and config.values[P.OBSERVER]['collision.contact_threshold'] \
        == 0.3
    for node in P.NODES:
        assert config.values[node] == scenario.values[node], node


def test_joint_stream_of_the_run_bag_equals_the_run(paper):
    """read_joint_stream gives back the run's stamps, times, q, v, effort and ground truth
    (1e-12), every sample, nothing skipped."""
    _, result, bag = paper
    stream = read_joint_stream(bag)
    received = received_of(result)
    stamp = series(result, 'stamp', 't')[received]
    assert isinstance(stream, JointStream) and len(stream) == received.sum()
    assert stream.joint_names == list(result.joint_names) and stream.skipped == {}
    assert stream.stamp_ns.dtype == np.int64
    np.testing.assert_array_equal(stream.stamp_ns, np.rint(stamp * NS).astype(np.int64))
    np.testing.assert_allclose(stream.t, stamp - stamp[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.q, result.q[received], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.v, result.v[received], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.effort, series(result, 'effort', 'tau')[received],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.truth, result.tau_d[received], rtol=0, atol=1e-12)
    assert stream.has_velocity and stream.stats.complete
    assert stream.counts == {'/joint_states': len(stream),
                             '/almega_sim/true_disturbance': len(stream)}
    assert stream.metadata['almega_fto_ros']['scenario'] == 'paper_table1'
    assert read_joint_stream(bag, truth_topic=None).truth is None


def test_commands_as_torque_are_held_zero_order(paper):
    """With the command topic as torque, state k + 1 gets the command computed at k (the last
    one logged before it), which is the torque the plant applied up to it; state 0 precedes
    every command and is skipped."""
    _, result, bag = paper
    stream = read_joint_stream(bag, torque=COMMANDS)
    assert stream.skipped == {samples.SKIP_NO_COMMAND: 1}
    np.testing.assert_array_equal(stream.stamp_ns, np.rint(result.t[1:] * NS).astype(np.int64))
    np.testing.assert_allclose(stream.effort, result.tau_cmd[:-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.effort, result.tau[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.t, result.t[1:] - result.t[1], rtol=0, atol=1e-12)
    assert stream.counts[COMMANDS] == result.t.size


def test_zero_order_hold_uses_the_last_command_strictly_before_each_state(tmp_path):
    """Commands logged at 5, 15, 25 ns (one of the wrong length at 12): the state logged at 3
    is skipped; at 10 and 15 it holds the command of 5 (15 is not before 15); at 20 that of
    15; at 30 that of 25; a command with NaN makes its states non-finite."""
    names = JOINTS
    states = [(k * 1000, names, [0.0] * 3, [0.0] * 3, [9.0] * 3, log)
              for k, log in enumerate([3, 10, 15, 20, 30, 40])]
    commands = [(5, [1.0, 1.0, 1.0]), (12, [7.0, 7.0]), (15, [2.0, 2.0, 2.0]),
                (25, [3.0, 3.0, 3.0]), (35, [np.nan, 0.0, 0.0])]
    bag = write_states(tmp_path / 'zoh.mcap', states, commands=commands)
    stream = read_joint_stream(bag, torque=COMMANDS)
    assert stream.effort[:, 0].tolist() == [1.0, 1.0, 2.0, 3.0]
    assert stream.stamp_ns.tolist() == [1000, 2000, 3000, 4000]
    assert stream.skipped == {samples.SKIP_NO_COMMAND: 1, samples.SKIP_NON_FINITE: 1,
                              f'{COMMANDS}: wrong length': 1}
    with pytest.raises(SampleError) as err:
        read_joint_stream(bag, torque='/arm_controller/commands')
    assert 'no topic /arm_controller/commands' in one_line(err) and COMMANDS in str(err.value)


def test_report_on_the_run_bag_equals_evaluate_on_the_run(paper, tmp_path, capsys):
    """``report`` on the bag prints and writes the tables that ``evaluate`` computes from the
    run (its measured q, the primary estimate, the flag), to 1e-9, and exits 0 without
    warnings; with the noise off they are ``simulate``'s too (q = q_true)."""
    scenario, result, bag = paper
    np.testing.assert_array_equal(result.q, result.q_true)
    out_json = tmp_path / 'r.json'
    code = report.main([str(bag), '--no-plot', '--json', str(out_json)])
    captured = capsys.readouterr()
    assert code == 0 and captured.err == '', captured.err
    events = events_from_params(scenario.values[P.SIM], len(result.joint_names))
    want = evaluate(result.joint_names, result.t, result.q_des, result.q, result.tau_d,
                    {result.primary: result.tau_hat[result.primary]}, events, result.collision)
    got = json.loads(out_json.read_text())
    assert sorted(got) == sorted(want)
    for key, table in want.items():
        expected = table.to_dict()
        assert got[key]['joints'] == expected['joints']
        for name, column in expected['columns'].items():
            np.testing.assert_allclose(got[key]['columns'][name]['values'], column['values'],
                                       rtol=0, atol=1e-9, err_msg=f'{key} {name}')
        assert table.to_text() in captured.out
    assert f'{result.t.size} samples' in captured.out


def test_jittered_stamps_and_dropped_samples(tmp_path):
    """A run with ``stamp`` (jittered) and ``received`` (drops): the states, truth and
    estimates carry the received samples at their stamps, the commands every sample; read
    back, each received state k > 0 holds the command of k - 1. An existing path is refused
    without overwrite; a series of the wrong shape is refused."""
    run = synthetic_run()
    bag = write_run_bag(run, tmp_path / 'jitter.mcap')
    stream = read_joint_stream(bag)
    kept = run.received
    np.testing.assert_array_equal(stream.stamp_ns, np.rint(run.stamp[kept] * NS).astype(int))
    np.testing.assert_array_equal(stream.effort, run.tau[kept])
    np.testing.assert_array_equal(stream.truth, run.tau_d[kept])
    assert stream.counts == {'/joint_states': kept.sum(),
                             '/almega_sim/true_disturbance': kept.sum()}
    held = read_joint_stream(bag, torque=COMMANDS)
    index = np.flatnonzero(kept)[1:]
    np.testing.assert_array_equal(held.effort, run.tau_cmd[index - 1])
    assert held.counts[COMMANDS] == run.t.size
    meta = held.metadata['almega_fto_ros']
    assert meta['params_yaml'] == '' and meta['observer'] == 'fto_momentum'
    assert float(meta['rate_hz']) == pytest.approx(1000.0)
    with pytest.raises(ParameterError) as err:
        write_run_bag(run, bag)
    assert 'overwrite' in one_line(err)
    write_run_bag(run, bag, overwrite=True)
    run.q = run.q[:, :2]
    with pytest.raises(ParameterError) as err:
        write_run_bag(run, tmp_path / 'bad.mcap')
    assert 'RunResult.q' in one_line(err)


def synthetic_run() -> SimpleNamespace:
    """A 1 s run at 1 kHz of closed-form series: the paper reference tracked with an error,
    tau_d = sin t + a 20 N·m step at 0.6 s, an estimate lagging 30 samples, a false flag at
    0.30-0.33 s and the step's flag from 0.605 s; stamps jittered by +-20 us, every 97th
    sample (from the 50th) dropped."""
    k = np.arange(1001)
    t = k * 1e-3
    j = np.arange(3)
    q_des = np.sin(t)[:, None] * np.ones(3)
    tau_d = np.sin(t)[:, None] + 20.0 * (t >= 0.6)[:, None] * np.ones(3)
    tau_hat = np.vstack([np.zeros((30, 3)), tau_d[:-30]]) + 0.01 * np.cos(50 * t)[:, None]
    return SimpleNamespace(
        joint_names=list(JOINTS), t=t, primary='fto_momentum',
        q=q_des + 1e-3 * np.sin(7 * t[:, None] + j), v=np.cos(t)[:, None] + 0 * j,
        q_des=q_des, tau=10 * np.sin(3 * t[:, None] + j),
        tau_cmd=10 * np.sin(3 * t[:, None] + 0 * j),
        tau_d=tau_d, tau_hat={'fto_momentum': tau_hat, 'gmo': 0 * tau_hat},
        collision=((t >= 0.30) & (t < 0.33)) | (t >= 0.605),
        stamp=t + 1e-6 * ((k * 7) % 41 - 20) * (k > 0), received=(k % 97) != 50)


def synthetic_scenario():
    """The paper_step scenario with its step at 0.6 s and the low thresholds."""
    return load_scenario('paper_step', {P.SIM: {'disturbance.step20.t_start': 0.6},
                                        **THRESHOLDS})


def report_text(bag: Path) -> List[str]:
    """Run ``report BAG --no-plot``; return the exit status, stdout without its first line
    (the path, size and read time) and stderr, as lines."""
    out, err = io.StringIO(), io.StringIO()
    code = report.run(report.parse_args([str(bag), '--no-plot']), out, err)
    return ([f'exit {code}'] + out.getvalue().splitlines()[1:] + ['-- stderr --']
            + err.getvalue().splitlines())


def golden_text(directory: Path) -> str:
    """Write the synthetic run's bag with and without the scenario's parameters (the report's
    defaults then apply) into ``directory``; return the report's text of both."""
    lines = []
    for name, values in (('with metadata', synthetic_scenario()), ('without metadata', None)):
        bag = write_run_bag(synthetic_run(), directory / f'{name.replace(" ", "_")}.mcap',
                            values)
        lines += [f'== {name} =='] + report_text(bag)
    return '\n'.join(lines)


def test_report_prints_the_golden_tables(tmp_path):
    """The report of the synthetic run prints what the report printed before the move of its
    reading into recording.samples, line for line (see the module docstring)."""
    assert golden_text(tmp_path) == GOLDEN.read_text().rstrip('\n')


# -- other robots' bags ----------------------------------------------------------------------


def test_driver_bag_with_extra_joints_in_another_order_and_no_velocity(tmp_path):
    """A rosbag2 directory (rosbags, MCAP storage) whose JointStates carry a gripper joint
    first and the arm's joints in reverse order, with empty velocity: mapped by name to the
    joints asked for; v NaN and has_velocity False; no truth topic: truth None; by default
    the joints are the first message's, in its order."""
    directory = tmp_path / 'rosbag2_driver'
    names = ['gripper', 'joint_3', 'joint_2', 'joint_1']
    rows = 50
    q = np.array([[0.01 * k + 0.1 * i for i in range(4)] for k in range(rows)])
    e = -q * 3.0
    with Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/joint_states', 'sensor_msgs/msg/JointState',
                                     typestore=JAZZY)
        for k in range(rows):
            msg = rosbags_joint_state(1_700_000_000 * NS + k * 2_000_000, names, q[k], [], e[k])
            writer.write(conn, 1_700_000_000 * NS + k * 2_000_000 + 500,
                         bytes(JAZZY.serialize_cdr(msg, 'sensor_msgs/msg/JointState')))
    assert (directory / 'metadata.yaml').is_file()
    stream = read_joint_stream(directory, joints=JOINTS)
    assert stream.joint_names == JOINTS and len(stream) == rows and stream.skipped == {}
    np.testing.assert_array_equal(stream.q, q[:, [3, 2, 1]])
    np.testing.assert_array_equal(stream.effort, e[:, [3, 2, 1]])
    assert not stream.has_velocity and np.isnan(stream.v).all() and stream.v.shape == (rows, 3)
    assert stream.truth is None
    np.testing.assert_allclose(stream.t, np.arange(rows) * 0.002, rtol=0, atol=1e-12)
    default = read_joint_stream(directory)
    assert default.joint_names == names
    np.testing.assert_array_equal(default.q, q)


def test_bad_samples_are_skipped_and_counted_per_reason(tmp_path):
    """NaN and inf values, a missing joint, a duplicated name, a wrong array length, a
    repeated and a backwards stamp: each sample skipped once, under its reason; the others
    kept in order; velocity present in every kept sample."""
    good = [0.1, 0.2, 0.3]
    msgs = []

    def add(stamp, names=JOINTS, q=good, v=good, e=good):
        msgs.append((stamp, names, q, v, e, len(msgs) * 10 + 1))

    add(1000)
    add(2000, q=[0.1, np.nan, 0.3])              # non-finite
    add(3000, e=[0.1, 0.2, np.inf])              # non-finite
    add(4000, v=[np.nan, 0.2, 0.3])              # non-finite (velocity)
    add(5000, names=['joint_1', 'joint_2'], q=good[:2], v=good[:2], e=good[:2])  # missing
    add(6000, names=['joint_1', 'joint_2', 'joint_3', 'joint_3'], q=good + [0.0],
        v=good + [0.0], e=good + [0.0])          # duplicate name
    add(7000, q=good[:2])                        # wrong length
    add(8000)
    add(8000)                                    # repeated
    add(7500)                                    # backwards
    add(9000, names=['extra', 'joint_3', 'joint_2', 'joint_1'], q=[5.0] + good[::-1],
        v=[5.0] + good[::-1], e=[5.0] + good[::-1])
    bag = write_states(tmp_path / 'bad.mcap', msgs)
    stream = read_joint_stream(bag, joints=JOINTS)
    assert stream.stamp_ns.tolist() == [1000, 8000, 9000]
    assert stream.skipped == {samples.SKIP_NON_FINITE: 3, samples.SKIP_MISSING_JOINTS: 1,
                              samples.SKIP_DUPLICATE_NAMES: 1, samples.SKIP_LENGTHS: 1,
                              samples.SKIP_REPEATED: 1, samples.SKIP_BACKWARDS: 1}
    np.testing.assert_array_equal(stream.q, [good] * 3)
    assert stream.has_velocity and stream.counts == {'/joint_states': len(msgs)}


def test_errors_are_one_line_and_name_what_the_bag_has(tmp_path):
    """No such topic (the bag's topics named), no such joints (the bag's joints named), no
    usable sample (the reasons counted), a topic of another type, not a bag: one line each."""
    nan_states = [(k, JOINTS, [np.nan] * 3, [], [0.0] * 3, k + 1) for k in range(5)]
    bag = write_states(tmp_path / 'a.mcap', nan_states, topic='/robot/joint_states')
    with pytest.raises(SampleError) as err:
        read_joint_stream(bag)
    assert 'no topic /joint_states' in one_line(err) and '/robot/joint_states' in str(err.value)
    with pytest.raises(SampleError) as err:
        read_joint_stream(bag, topic='/robot/joint_states', joints=['joint_1', 'wrist'])
    text = one_line(err)
    assert 'no joint(s) wrist' in text and 'joint_1, joint_2, joint_3' in text
    with pytest.raises(SampleError) as err:
        read_joint_stream(bag, topic='/robot/joint_states')
    assert 'no usable sample' in one_line(err) and 'non-finite values 5' in str(err.value)
    with BagWriter(tmp_path / 'b.mcap') as writer:
        writer.add_topic('/joint_states', 'std_msgs/msg/Bool')
        writer.write('/joint_states', bool_cdr(True), 1)
    with pytest.raises(SampleError) as err:
        read_joint_stream(tmp_path / 'b.mcap')
    assert 'has type std_msgs/msg/Bool, not sensor_msgs/msg/JointState' in one_line(err)
    (tmp_path / 'c.mcap').write_text('not a bag')
    with pytest.raises(BagError) as err:
        read_joint_stream(tmp_path / 'c.mcap')
    assert 'is not an MCAP bag' in one_line(err)
    with pytest.raises(BagError) as err:
        read_joint_stream(tmp_path / 'missing')
    assert 'does not exist' in one_line(err)


def test_a_truncated_bag_gives_what_its_complete_chunks_hold(paper, tmp_path):
    """A bag cut at 60 % of its bytes (no summary): the samples of the complete chunks, a
    prefix of the run; stats say it is not complete. Cut inside the first chunk, without
    the topic: the error names the topics read."""
    _, result, bag = paper
    data = bag.read_bytes()
    cut = tmp_path / 'cut.mcap'
    with BagWriter(tmp_path / 'chunked.mcap', chunk_size=20_000, clock=lambda: 0.0) as writer:
        with open(bag, 'rb') as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if writer.channel_id(channel.topic) is None:
                    writer.add_topic(channel.topic, schema.name)
                writer.write(channel.topic, message.data, message.log_time)
    data = (tmp_path / 'chunked.mcap').read_bytes()
    cut.write_bytes(data[:int(len(data) * 0.6)])
    stream = read_joint_stream(cut)
    assert not stream.stats.complete and 100 < len(stream) < result.t.size
    np.testing.assert_array_equal(stream.q, result.q[:len(stream)])
    cut.write_bytes(data[:400])
    with pytest.raises(SampleError) as err:
        read_joint_stream(cut)
    assert 'no topic /joint_states' in one_line(err)


# -- time bounds ---------------------------------------------------------------------------


def test_parse_time_bound_seconds_or_percent():
    """Typed text states its unit ('s', 'ms', or 'N%' of the duration); a bare number other
    than 0 is refused with both readings offered; negative, malformed and > 100 % are
    refused."""
    assert parse_time_bound('0', 20.0) == 0.0
    with pytest.raises(ParameterError, match=r"'0\.7s' \(seconds\) or '70%'"):
        parse_time_bound('0.7', 20.0)
    with pytest.raises(ParameterError, match=r"'12s' \(seconds\) or '12%'"):
        parse_time_bound('12', 20.0)
    assert parse_time_bound('12s', 20.0) == parse_time_bound(' 12 s ', 20.0) == 12.0
    assert parse_time_bound('1500ms', 20.0) == 1.5
    assert parse_time_bound('70%', 20.0) == pytest.approx(14.0)
    assert parse_time_bound('100%', 20.0) == 20.0
    assert parse_time_bound(3, 20.0) == 3.0 and parse_time_bound(0.25, 1.0) == 0.25
    for bad in ('-1', 'abc', '120%', '5 min', '', 'nan', float('nan'), -2.0):
        with pytest.raises(ParameterError):
            parse_time_bound(bad, 20.0)


def test_select_keeps_the_interval(paper):
    """select('50%') keeps t >= half the duration, select(0.2, '0.4s') 0.2 <= t <= 0.4
    (bounds included, arrays cut alike, t unchanged); an empty or reversed interval is an
    error."""
    _, _, bag = paper
    stream = read_joint_stream(bag)
    half = stream.select('50%')
    assert half.t[0] >= 0.5 * stream.duration and half.t[-1] == stream.t[-1]
    assert len(half) == int((stream.t >= 0.5 * stream.duration).sum())
    part = stream.select(0.2, '0.4s')
    keep = (stream.t >= 0.2) & (stream.t <= 0.4)
    for name in ('stamp_ns', 't', 'q', 'v', 'effort', 'truth'):
        np.testing.assert_array_equal(getattr(part, name), getattr(stream, name)[keep])
    assert len(stream.select(None, None)) == len(stream)
    with pytest.raises(ParameterError):
        stream.select('0.9s', '0.1s')
    with pytest.raises(SampleError):
        stream.select('2s')


# -- CDR, decoding, progress, speed ----------------------------------------------------------


def test_cdr_encoders_give_rosbags_bytes_and_decode_with_mcap_ros2():
    """The run_bag encoders produce exactly rosbags' CDR bytes, which mcap-ros2-support
    decodes to the same values (JointState with an empty velocity, Float64MultiArray with
    and without a dimension, Bool)."""
    T = JAZZY.types
    js = joint_state_cdr(12 * NS + 345, ['a', 'bb', 'ccc'], [1.0, 2.0, 3.0], [], [4.0, 5.0, 6.0])
    assert js == bytes(JAZZY.serialize_cdr(rosbags_joint_state(
        12 * NS + 345, ['a', 'bb', 'ccc'], [1.0, 2.0, 3.0], [], [4.0, 5.0, 6.0]),
        'sensor_msgs/msg/JointState'))
    layout = T['std_msgs/msg/MultiArrayLayout']
    dim = T['std_msgs/msg/MultiArrayDimension'](label='joints', size=3, stride=3)
    for label, dims in (('joints', [dim]), ('', [])):
        want = T['std_msgs/msg/Float64MultiArray'](layout=layout(dim=dims, data_offset=0),
                                                   data=np.array([1.5, -2.0, 3.25]))
        assert float64_multi_array_cdr([1.5, -2.0, 3.25], label) == bytes(
            JAZZY.serialize_cdr(want, 'std_msgs/msg/Float64MultiArray'))
    for value in (True, False):
        assert bool_cdr(value) == bytes(JAZZY.serialize_cdr(T['std_msgs/msg/Bool'](
            data=value), 'std_msgs/msg/Bool'))
    schema = message_schema('sensor_msgs/msg/JointState')
    decode = DecoderFactory().decoder_for('cdr', SimpleNamespace(
        name=schema.name, encoding='ros2msg', data=schema.text.encode(), id=1))
    msg = decode(js)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    assert list(msg.name) == ['a', 'bb', 'ccc'] and list(msg.effort) == [4.0, 5.0, 6.0]


def test_fast_decoder_equals_mcap_ros2_in_both_byte_orders():
    """The JointState decoder of samples gives mcap-ros2-support's values for little- and
    big-endian payloads, with trailing padding (as rclpy leaves it), and falls back to it for
    a payload it cannot parse (the error then names the topic)."""
    schema = message_schema('sensor_msgs/msg/JointState')
    mcap_schema = SimpleNamespace(name=schema.name, encoding='ros2msg',
                                  data=schema.text.encode(), id=1)
    channel = SimpleNamespace(topic='/joint_states', message_encoding='cdr')
    decoder = samples._ChannelDecoder(Path('x.mcap'), channel, mcap_schema)
    assert decoder.fast is not None
    generic = DecoderFactory().decoder_for('cdr', mcap_schema)
    msg = rosbags_joint_state(7 * NS + 9, ['j1', 'joint_two'], [0.5, -1.25], [2.0, 1e-300],
                              [np.pi, -np.e])
    for little in (True, False):
        data = bytes(JAZZY.serialize_cdr(msg, 'sensor_msgs/msg/JointState',
                                         little_endian=little)) + b'\xab\xcd\xef\x01'
        got = decoder(data)
        want = generic(data)
        assert got.stamp_ns == 7 * NS + 9 and got.name == tuple(want.name)
        for name in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(got, name), np.asarray(getattr(want, name)))
    with pytest.raises(BagError) as err:
        decoder(data[:30])
    assert 'cannot decode a message on /joint_states' in one_line(err)


def test_progress_bar_is_tqdm_shown_when_forced_or_on_a_terminal():
    """progress(): a tqdm bar that draws on the given stream when forced, stays silent when
    disabled or (auto) when the stream is not a terminal, and counts the updates."""
    stream = io.StringIO()
    bar = progress(1000, 'reading run.mcap', True, file=stream)
    for _ in range(10):
        bar.update(100)
    bar.close()
    text = stream.getvalue()
    assert 'reading run.mcap' in text and '100%' in text and '1.00k/1.00k' in text
    assert bar.n == 1000
    for enabled in (None, False):
        stream = io.StringIO()
        bar = progress(1000, 'x', enabled, file=stream)
        bar.update(1000)
        bar.close()
        assert stream.getvalue() == '' and bar.disable

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Terminal()
    bar = progress(None, 'x', None, file=stream)
    bar.update(5)
    bar.close()
    assert '5' in stream.getvalue()


def test_reading_60000_joint_states_of_7_joints_gives_every_sample(tmp_path):
    """60 000 JointStates of 7 joints (a minute at 1 kHz; the bag the benchmark times,
    bench/tools.py): every sample read, in order, each value as written."""
    bag = write_long_bag(tmp_path / 'long.mcap', READ_ROWS, READ_JOINTS)
    stream = read_joint_stream(bag)
    assert len(stream) == 60_000 and stream.q.shape == (60_000, 7)
    k = np.arange(60_000)
    np.testing.assert_array_equal(stream.stamp_ns, k * 1_000_000)
    np.testing.assert_array_equal(stream.q, np.sin(1e-3 * k[:, None] + np.arange(7)))
    np.testing.assert_array_equal(stream.v, -stream.q)
    np.testing.assert_array_equal(stream.effort, 0.5 * stream.q)


def _golden_main(argv: List[str]) -> int:
    """``golden OUT``: write the synthetic bag and the report's text of it to OUT."""
    import tempfile
    if len(argv) != 2 or argv[0] != 'golden':
        print('usage: test_samples.py golden OUT.txt', file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        Path(argv[1]).write_text(golden_text(Path(tmp)) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(_golden_main(sys.argv[1:]))
