"""Node ``mcap_recorder``: records topics to an MCAP bag in the rosbag2 layout.

A stand-in for ``ros2 bag record -s mcap`` where rosbag2 is not installed (pip-only ROS). The
node subscribes each recorded topic with ``raw=True`` (the CDR bytes as received, never
deserialized) and appends them to a :class:`~almega_fto_ros.recording.writer.BagWriter`.

Parameters (all read-only):
    output (string): The ``.mcap`` file; empty for ``almega_<YYYYmmdd_HHMMSS>.mcap`` in the
        working directory.
    topics (string[]): Topics to record; empty for every topic that has a publisher (in a
        namespace: every topic under it, and the global ones of
        :data:`~almega_fto_ros.nodes.conversions.GLOBAL_TOPICS`).
    overwrite (bool): Replace an existing output file (default false: refuse).
    chunk_size (int): Chunk size [bytes of message records] (default 1 MiB).
    max_chunk_interval (double): Write a chunk at least this often [s] (default 1.0): a
        SIGKILL loses at most about this much.
    discovery_period (double): How often to look for new topics [s] (default 0.5).
    qos_depth (int): Keep-last depth of the recorder's subscriptions (default 1000, >= 100).
    metadata (string[]): ``key=value`` strings stored in the bag's ``almega_fto_ros`` Metadata
        record (e.g. the scenario's parameters, for the report).
    progress_every (int): Publish ``~/progress`` (std_msgs/UInt64: the messages of
        ``progress_topic`` recorded so far) every this many of them; 0 (default) for never.
        A lockstep simulator with ``lockstep_gates: [/mcap_recorder/progress]`` then never
        outruns the recorder (``bringup --record`` in lockstep sets both): the bag of a
        lockstep run is complete whatever the load.
    progress_topic (string): The topic counted for ``~/progress`` (default ``/joint_states``).
    progress_readers (int): Before the first ``~/progress``, wait until it has matched this many
        readers (at most 10 s; :mod:`almega_fto_ros.nodes.lockstep`): a progress message
        written before the simulator's gate matched is lost, and a lockstep simulator that
        misses the first ones waits for good (``bringup --record`` in lockstep sets 1); 0
        (default): no wait.

Subscriptions copy the publishers' reliability and durability (reliable only if every publisher
is, transient-local only if every publisher is), as rosbag2 does, and the publishers' offered QoS
is stored in the channel metadata ``offered_qos_profiles``. Topics that appear later are picked
up every ``discovery_period``. Time stamps: ``log_time`` = reception time (the middleware's
reception timestamp, or the ROS clock when ``use_sim_time`` is true), ``publish_time`` =
``header.stamp`` for stamped types, else the DDS source timestamp.

SIGINT and SIGTERM finish the file (last chunk, summary, footer) and print one line per topic,
``<topic>: <count>``, to stdout. Before that the recorder takes what has already arrived
(until its subscriptions are quiet for :data:`DRAIN_QUIET`): the last messages of peers that
stopped just before it are in the bag.
"""

import signal
import sys
import time
from typing import Callable, Dict, List, Optional, Set

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.topic_endpoint_info import TopicEndpointInfo
from std_msgs.msg import UInt64

from ..errors import AlmegaFtoError, ParameterError
from ..recording.schema import SchemaError
from ..recording.writer import (BagWriter, DEFAULT_CHUNK_SIZE, DEFAULT_MAX_CHUNK_INTERVAL,
                                DURABILITY_POLICIES, DURATION_INFINITE_NS, HISTORY_POLICIES,
                                LIVELINESS_POLICIES, OfferedQos, RELIABILITY_POLICIES)
from .executor import FastLane, Spinner, steady_timer
from .lockstep import MATCH_TIMEOUT, LockstepReaders
from .parameters import RuntimeParameters, declare_plain
from .graph import GraphTopics, import_type, request_qos

NODE_NAME = 'mcap_recorder'
#: Smallest keep-last depth of the recorder's subscriptions.
MIN_QOS_DEPTH = 100


def default_output() -> str:
    """Return ``almega_<YYYYmmdd_HHMMSS>.mcap`` (local time)."""
    return time.strftime('almega_%Y%m%d_%H%M%S.mcap')


def _policy_name(policy, allowed: tuple) -> str:
    """Return the rmw name of an rclpy QoS policy enum (``RELIABLE`` -> ``reliable``)."""
    name = getattr(policy, 'name', str(policy)).lower()
    return name if name in allowed else 'unknown'


def _duration_ns(duration: Duration) -> int:
    nanoseconds = int(duration.nanoseconds)
    return min(max(nanoseconds, 0), DURATION_INFINITE_NS)


def offered_qos(info: TopicEndpointInfo) -> OfferedQos:
    """Convert one publisher's endpoint info to the rosbag2 QoS record.

    Args:
        info: From ``Node.get_publishers_info_by_topic``.

    Returns:
        The offered QoS with rmw policy names and durations [ns].
    """
    qos = info.qos_profile
    return OfferedQos(
        history=_policy_name(qos.history, HISTORY_POLICIES),
        depth=max(int(qos.depth), 0),
        reliability=_policy_name(qos.reliability, RELIABILITY_POLICIES),
        durability=_policy_name(qos.durability, DURABILITY_POLICIES),
        deadline_ns=_duration_ns(qos.deadline),
        lifespan_ns=_duration_ns(qos.lifespan),
        liveliness=_policy_name(qos.liveliness, LIVELINESS_POLICIES),
        liveliness_lease_duration_ns=_duration_ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


def parse_metadata(entries: List[str]) -> Dict[str, str]:
    """Parse ``key=value`` strings into a dict.

    Raises:
        ParameterError: An entry without ``=`` or with an empty key.
    """
    result = {}
    for entry in entries:
        key, sep, value = entry.partition('=')
        if not sep or not key.strip():
            raise ParameterError(f'{NODE_NAME}.metadata', entry, "'key=value' strings")
        result[key.strip()] = value
    return result


class McapRecorder(Node):
    """Records topics (raw CDR) into an MCAP bag; see the module docstring.

    Raises:
        ParameterError: A parameter is out of range, or the output exists without overwrite.
    """

    writer: BagWriter

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        output = self._declare('output', '', 'The .mcap file to write; empty for '
                               'almega_<YYYYmmdd_HHMMSS>.mcap', 'a file path')
        topics = self._declare('topics', [], 'Topics to record; empty for every topic',
                               'a list of topic names', string_array=True)
        overwrite = self._declare('overwrite', False, 'Replace an existing output file',
                                  'true or false')
        chunk_size = self._declare('chunk_size', DEFAULT_CHUNK_SIZE,
                                   'Chunk size [bytes of message records]',
                                   'an integer in [64, 2**31]', integer_range=(64, 2 ** 31))
        interval = self._declare('max_chunk_interval', DEFAULT_MAX_CHUNK_INTERVAL,
                                 'Write a chunk at least this often [s] (bounds the loss '
                                 'of a SIGKILL)', 'a number in [0.01, 3600] [s]',
                                 float_range=(0.01, 3600.0))
        discovery = self._declare('discovery_period', 0.5,
                                  'How often to look for new topics [s]',
                                  'a number in [0.01, 3600] [s]', float_range=(0.01, 3600.0))
        self._depth = self._declare('qos_depth', 1000,
                                    'Keep-last depth of the recorder subscriptions',
                                    f'an integer in [{MIN_QOS_DEPTH}, 100000]',
                                    integer_range=(MIN_QOS_DEPTH, 100000))
        metadata = parse_metadata(self._declare(
            'metadata', [], "'key=value' strings stored in the bag's almega_fto_ros "
            'Metadata record', "a list of 'key=value' strings", string_array=True))
        self._progress_every = self._declare(
            'progress_every', 0, 'Publish ~/progress every this many messages of '
            'progress_topic (0: never)', 'an integer in [0, 1000]', integer_range=(0, 1000))
        self._progress_topic = self.resolve_topic_name(self._declare(
            'progress_topic', 'joint_states', 'The topic whose recorded messages ~/progress '
            'counts', 'a topic name'))
        self._progress = (self.create_publisher(UInt64, '~/progress', 10)
                          if self._progress_every else None)
        readers = self._declare('progress_readers', 0, 'Readers ~/progress waits for before '
                                'its first message (0: none)', 'an integer in [0, 100]',
                                integer_range=(0, 100))
        self.progress_readers = LockstepReaders(
            self, [(self._progress, readers)] if self._progress else [], MATCH_TIMEOUT)
        self._graph = GraphTopics(self, topics)
        self._wanted: Optional[Set[str]] = self._graph.wanted
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        # a recording keeps its time base: use_sim_time is refused at run time
        self.runtime = RuntimeParameters(self, None, {}, fixed={
            'use_sim_time': 'unchanged while recording: the log times of the bag keep their '
                            'time base (restart the recorder to change it)'})
        try:
            self.writer = BagWriter(output or default_output(), overwrite=overwrite,
                                    chunk_size=chunk_size, max_chunk_interval=interval,
                                    metadata=metadata)
        except ParameterError as exc:
            raise ParameterError(f'{NODE_NAME}.output', exc.value, exc.expected) from None
        self._recorded: Dict[str, object] = {}
        #: The recorded topics' raw subscriptions, taken outside the executor (a Spinner).
        self.fast_lane = FastLane([])
        self.get_logger().info(
            f'recording {"every topic" if self._wanted is None else sorted(self._wanted)} '
            f'to {self.writer.path}')
        self.discover()
        self._discovery_timer = steady_timer(self, discovery, self.discover)
        self._flush_timer = steady_timer(self, max(interval / 4.0, 0.01),
                                         self.writer.flush_if_due)

    def _declare(self, name: str, default, description: str, expected: str, **kwargs):
        """Declare one of the recorder's read-only parameters (:func:`declare_plain`)."""
        return declare_plain(self, name, default, description, expected, **kwargs)

    # -- discovery ---------------------------------------------------------------------------

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher and is not recorded yet."""
        for topic, type_name, publishers in self._graph.new():
            self._record(topic, type_name, publishers)

    def _record(self, topic: str, type_name: str, publishers: List[TopicEndpointInfo]) -> None:
        try:
            msg_type = import_type(type_name)
            channel = self.writer.add_topic(
                topic, type_name, [offered_qos(p) for p in publishers],
                type_hash=str(getattr(publishers[0], 'topic_type_hash', '') or ''))
        except (SchemaError, ImportError, AttributeError, ValueError) as exc:
            self.get_logger().warning(f'not recording {topic} [{type_name}]: {exc}')
            return
        qos = request_qos(publishers, self._depth)
        callback = self._callback(channel)
        if self._progress is not None and topic == self._progress_topic:
            callback = self._counting(callback)
        self._recorded[topic] = self.create_subscription(msg_type, topic, callback, qos,
                                                         raw=True)
        self.fast_lane.add(self._recorded[topic])
        self.get_logger().info(
            f'recording {topic} [{type_name}] ({qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}, {len(publishers)} publisher(s))')

    def _callback(self, channel: int) -> Callable[[bytes, dict], None]:
        """Return the hot-path callback of one channel: append the bytes, nothing else."""
        write = self.writer.write_channel
        if self._sim_time:
            clock = self.get_clock()

            def on_message(data: bytes, info: dict) -> None:
                write(channel, data, clock.now().nanoseconds, info['source_timestamp'],
                      info['publication_sequence_number'] or 0)
        else:
            time_ns = time.time_ns

            def on_message(data: bytes, info: dict) -> None:
                write(channel, data, info['received_timestamp'] or time_ns(),
                      info['source_timestamp'], info['publication_sequence_number'] or 0)
        return on_message

    def _counting(self, callback: Callable[[bytes, dict], None]) -> Callable[[bytes, dict], None]:
        """Wrap the progress topic's callback: count, and publish ``~/progress`` every
        ``progress_every`` messages (after writing them)."""
        every, publish, msg = self._progress_every, self._progress.publish, UInt64()
        wait = self.progress_readers.wait
        count = [0]

        def on_message(data: bytes, info: dict) -> None:
            callback(data, info)
            count[0] += 1
            if count[0] % every == 0:
                msg.data = count[0]
                wait()     # the first one: until the lockstep simulator's gate matched
                publish(msg)
        return on_message

    # -- end ---------------------------------------------------------------------------------

    def finish(self) -> Dict[str, int]:
        """Close the bag (last chunk, summary, footer).

        Returns:
            ``{topic: messages recorded}`` for every recorded topic, and 0 for every topic of
            the ``topics`` parameter that never had a publisher.
        """
        for timer in (self._discovery_timer, self._flush_timer):
            timer.cancel()
        self.writer.close()
        counts = self.writer.topic_counts()
        for topic in sorted(self._wanted or ()):
            counts.setdefault(topic, 0)
        return counts


#: After SIGINT/SIGTERM the recorder still takes what has arrived, until nothing new has come for
#: DRAIN_QUIET [s] (at most DRAIN_LIMIT [s]): the messages its peers sent before they stopped
#: (bringup stops the recorder last) are in the bag.
DRAIN_QUIET = 0.2
DRAIN_LIMIT = 3.0


def drain(spinner: Spinner, node: McapRecorder) -> int:
    """Serve the recorder's subscriptions until they are quiet; return the messages taken."""
    start = time.monotonic()
    first = last = node.writer.message_count
    quiet_since = start
    while time.monotonic() - start < DRAIN_LIMIT:
        spinner.spin_once(DRAIN_QUIET / 4)
        count = node.writer.message_count
        if count != last:
            last, quiet_since = count, time.monotonic()
        elif time.monotonic() - quiet_since >= DRAIN_QUIET:
            break
    return last - first


class _StopRequest:
    """Set by the SIGINT/SIGTERM handler; the spin loop checks it between callbacks.

    A flag (instead of rclpy's KeyboardInterrupt) so that a signal never interrupts a write
    half-way: the file stays consistent and is finished in ``main``'s ``finally``.
    """

    signum: int = 0

    def __call__(self, signum: int, frame) -> None:
        self.signum = signum


def main(args: Optional[List[str]] = None) -> int:
    """Run the recorder until SIGINT or SIGTERM, finish the bag, print per-topic counts.

    Args:
        args: Command-line arguments (``--ros-args -p output:=...``); None for ``sys.argv``.

    Returns:
        0 on success, 2 on a parameter error.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopRequest()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node: Optional[McapRecorder] = None
    code = 0
    try:
        node = McapRecorder()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = Spinner(executor, [node])   # the recorded topics in the node's fast lane
        while not stop.signum and rclpy.ok():
            spinner.spin_once(0.1)
        if stop.signum and rclpy.ok():
            drain(spinner, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except AlmegaFtoError as exc:
        print(f'{NODE_NAME}: {exc}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            try:
                counts = node.finish()
                for topic, count in counts.items():
                    print(f'{topic}: {count}')
                sys.stdout.flush()
                print(f'{NODE_NAME}: wrote {sum(counts.values())} messages in '
                      f'{node.writer.chunk_count} chunks to {node.writer.path}', file=sys.stderr)
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
