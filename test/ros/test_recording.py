"""The mcap_recorder node: every message recorded, every reader decodes them, kills and bad
set-ups (the bag format without ROS is test/recording/test_bags.py's).

Every bag is checked with bag_checks.py's readers, which share no code with the writer. The
tests run the recorder (and a test publisher) as subprocesses, each test on its own
``ROS_DOMAIN_ID`` with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

Run as a script, this file is also the test publisher and a small benchmark:

    PYTHONPATH=.:test python test/ros/test_recording.py publish --count N --rate HZ [...]
    PYTHONPATH=.:test python test/ros/test_recording.py bench --rate HZ --seconds S

(``--rate``: messages per second on each of the four topics).
"""

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Dict, List, Optional

from mcap.reader import make_reader
import pytest
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

from almega_fto_ros.recording import BagError, BagReader, read_bag, ReadStats
from almega_fto_ros.recording.reader import count_messages

from bag_checks import (expected, expected_stamp_ns, first_difference, read_with_all_readers,
                        reduce, TOPICS)
import rostest
from rostest import OtherLoad, unique_domain

ROOT = Path(__file__).resolve().parents[2]


# -- the node ------------------------------------------------------------------------------------

def ros_env(domain: int) -> Dict[str, str]:
    """Return the environment of a ROS subprocess of one test: own domain, localhost only
    (:func:`rostest.ros_env`), the test folder importable (this file is also the test
    publisher), no static peers."""
    env = rostest.ros_env(domain)
    env['PYTHONPATH'] = str(ROOT / 'test') + os.pathsep + env['PYTHONPATH']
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


def recorded(path: Path, topic: str) -> int:
    """Return the messages of ``topic`` in the live bag's flushed chunks (0 before the file
    exists or while its header is not written yet)."""
    try:
        return count_messages(path).get(topic, 0) if path.exists() else 0
    except BagError:
        return 0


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


@pytest.mark.deadline('the recorder logs a message within 5 s of its sending (the log '
                      "time of an unstamped message is the recorder's clock)")
def test_recorder_records_every_message_and_every_reader_decodes_them(tmp_path):
    """Zero loss end to end: the four project topics, published after matching, SIGINT, 3 readers.

    Checks the count and every field value per topic with read_bag, mcap_ros2 and rosbags,
    the rosbag2 layout (profile, encodings, QoS metadata with the publisher's QoS, type hash
    consistent with the schema, statistics, zstd), publish_time = header.stamp, the per-topic
    counts the recorder prints, and the metadata record. The log time's lag behind the
    source timestamp is a real-time figure: < 5 s, or < 20 s with more other load than CI's
    one busy core (:data:`rostest.CI_LOAD`).
    """
    count, rate = 300, 200.0
    env = ros_env(unique_domain())
    path = tmp_path / 'run.mcap'
    recorder = publisher = None
    load = OtherLoad().start()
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
        load.stop()
    printed = dict(line.rsplit(': ', 1) for line in out.splitlines() if line.startswith('/'))
    assert {topic: int(printed[topic]) for topic in TOPICS} == {topic: count for topic in TOPICS}

    want = {topic: [expected(topic, i) for i in range(count)] for topic in TOPICS}
    results = read_with_all_readers(path)
    for name, got in results.items():
        ours = {t: got.get(t) for t in TOPICS}
        assert ours == want, (name, first_difference(ours, want))
        same = got == results['read_bag']   # /rosout and /parameter_events too
        assert same, (name, first_difference(got, results['read_bag']))
    assert ('mcap_recorder', f'recording every topic to {path}') in results['read_bag']['/rosout']
    index = {topic: 0 for topic in TOPICS}
    for m in read_bag(path, topics=list(TOPICS)):
        stamp = expected_stamp_ns(m.topic, index[m.topic])
        index[m.topic] += 1
        if stamp is not None:
            assert m.publish_time_ns == stamp
        else:  # unstamped: the DDS source timestamp, shortly before reception
            assert 0 <= m.log_time_ns - m.publish_time_ns < load.bound(5, 20) * 1_000_000_000, (
                m.log_time_ns - m.publish_time_ns, f'other load {load.cores} cores')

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
    env = ros_env(unique_domain())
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
    env = ros_env(unique_domain())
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
        while time.monotonic() < deadline and not recorded(stopped, '/rosout'):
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
    env = ros_env(unique_domain())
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
