"""MCAP bag writer following the rosbag2 conventions (pure Python, no rclpy).

What a file written by :class:`BagWriter` contains, as ``ros2 bag record -s mcap`` writes it:

- header profile ``ros2``;
- one Schema record per message type, encoding ``ros2msg`` (see :mod:`.schema`);
- one Channel record per topic, message encoding ``cdr``, metadata ``offered_qos_profiles``
  (rosbag2's YAML list, one mapping per publisher) and ``topic_type_hash`` (``RIHS01_...``,
  empty when unknown);
- Message records in zstd-compressed chunks, each chunk followed by its message indexes;
- a summary with the schemas, channels, a Statistics record, chunk and metadata indexes;
- a Metadata record (default name ``almega_fto_ros``) with user key/value strings, written at
  open time so that even a file whose recorder was killed carries it.

Time stamps: ``log_time`` is the receive time [ns]; ``publish_time`` is the message's own
``header.stamp`` for types whose first field is a ``std_msgs/Header`` (read from the CDR bytes
without deserializing), else the publish time the caller gives (e.g. the DDS source timestamp),
else the receive time.

Durability: a chunk is written and the file flushed when the chunk holds ``chunk_size`` bytes of
message records, or when its oldest message is ``max_chunk_interval`` seconds old (checked on
every write and by :meth:`BagWriter.flush_if_due`, which a recorder calls from a timer). So a
recorder killed with SIGKILL loses at most the messages of the last ``max_chunk_interval``
seconds (plus the timer period); :func:`almega_fto_ros.recording.reader.read_bag` reads the rest.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import struct
import time
from typing import BinaryIO, Callable, Dict, Iterable, Mapping, Optional, Sequence, Union

from mcap.writer import CompressionType, IndexType, LIBRARY_IDENTIFIER, Writer

from .. import __version__
from ..errors import ParameterError
from .schema import MessageSchema, SchemaBuilder

#: MCAP profile, schema encoding and message encoding of rosbag2 bags.
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'

#: Default name of the Metadata record holding the user's key/value strings.
METADATA_NAME = 'almega_fto_ros'

#: Default chunk size [bytes of uncompressed message records] and time bound [s].
DEFAULT_CHUNK_SIZE = 1024 * 1024
DEFAULT_MAX_CHUNK_INTERVAL = 1.0

#: rmw's "infinite" duration [ns] (RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}).
DURATION_INFINITE_NS = 2 ** 63 - 1

HISTORY_POLICIES = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY_POLICIES = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY_POLICIES = ('system_default', 'transient_local', 'volatile', 'unknown',
                       'best_available')
LIVELINESS_POLICIES = ('system_default', 'automatic', 'manual_by_topic', 'unknown',
                       'best_available')

# Bytes of an MCAP Message record besides its payload: opcode 1, length 8, channel id 2,
# sequence 4, log time 8, publish time 8.
_MESSAGE_RECORD_OVERHEAD = 31
# CDR encapsulation identifiers (2nd byte; the 1st is 0) whose payload starts with the first
# field, not with a delimiter header: CDR_BE, CDR_LE, PLAIN_CDR2_BE, PLAIN_CDR2_LE.
_STAMP_BIG_ENDIAN = {0x00: True, 0x01: False, 0x06: True, 0x07: False}
_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')


@dataclass(frozen=True)
class OfferedQos:
    """The QoS one publisher offers on a topic, in rosbag2's vocabulary (rmw policy names).

    Attributes:
        history: One of :data:`HISTORY_POLICIES` (DDS discovery reports ``unknown``).
        depth: History depth (0 when unknown).
        reliability: One of :data:`RELIABILITY_POLICIES`.
        durability: One of :data:`DURABILITY_POLICIES`.
        deadline_ns: Deadline [ns]; :data:`DURATION_INFINITE_NS` for none.
        lifespan_ns: Lifespan [ns]; :data:`DURATION_INFINITE_NS` for none.
        liveliness: One of :data:`LIVELINESS_POLICIES`.
        liveliness_lease_duration_ns: Lease duration [ns]; :data:`DURATION_INFINITE_NS` for none.
        avoid_ros_namespace_conventions: The rmw flag of that name.
    """

    history: str = 'unknown'
    depth: int = 0
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = DURATION_INFINITE_NS
    lifespan_ns: int = DURATION_INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = DURATION_INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        """Check the policy names and durations.

        Raises:
            ParameterError: A policy name not in its list, or a negative depth or duration.
        """
        for name, value, allowed in (('history', self.history, HISTORY_POLICIES),
                                     ('reliability', self.reliability, RELIABILITY_POLICIES),
                                     ('durability', self.durability, DURABILITY_POLICIES),
                                     ('liveliness', self.liveliness, LIVELINESS_POLICIES)):
            if value not in allowed:
                raise ParameterError(f'qos.{name}', value, f'one of {list(allowed)}')
        for name in ('depth', 'deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ParameterError(f'qos.{name}', value, 'an integer >= 0')


def _duration_yaml(nanoseconds: int, indent: str) -> str:
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return f'\n{indent}  sec: {sec}\n{indent}  nsec: {nsec}'


def offered_qos_yaml(profiles: Sequence[OfferedQos]) -> str:
    """Return the ``offered_qos_profiles`` channel metadata: rosbag2's YAML list of profiles.

    The layout is the one rosbag2 (Jazzy, metadata version 9) writes: policies as rmw names,
    durations as ``{sec, nsec}`` mappings, one list item per publisher; ``[]`` when none.

    Args:
        profiles: The offered QoS of each publisher on the topic.

    Returns:
        The YAML text.
    """
    if not profiles:
        return '[]'
    items = []
    for qos in profiles:
        items.append(
            f'- history: {qos.history}\n'
            f'  depth: {qos.depth}\n'
            f'  reliability: {qos.reliability}\n'
            f'  durability: {qos.durability}\n'
            f'  deadline:{_duration_yaml(qos.deadline_ns, "  ")}\n'
            f'  lifespan:{_duration_yaml(qos.lifespan_ns, "  ")}\n'
            f'  liveliness: {qos.liveliness}\n'
            f'  liveliness_lease_duration:'
            f'{_duration_yaml(qos.liveliness_lease_duration_ns, "  ")}\n'
            f'  avoid_ros_namespace_conventions: '
            f'{"true" if qos.avoid_ros_namespace_conventions else "false"}')
    return '\n'.join(items)


def header_stamp_ns(data: bytes) -> Optional[int]:
    """Return ``header.stamp`` [ns] of a CDR message whose first field is a std_msgs/Header.

    The stamp (int32 sec, uint32 nanosec) is the first 8 bytes after the 4-byte encapsulation
    header, in the byte order the encapsulation names. Nothing else is deserialized.

    Args:
        data: The serialized message, as received on the wire.

    Returns:
        The stamp [ns since the clock's epoch]; None for an unknown encapsulation, a payload
        too short, a negative ``sec`` or ``nanosec`` >= 1e9.
    """
    if len(data) < 12 or data[0] != 0:
        return None
    big_endian = _STAMP_BIG_ENDIAN.get(data[1])
    if big_endian is None:
        return None
    sec, nanosec = (_STAMP_BE if big_endian else _STAMP_LE).unpack_from(data, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


def _check_metadata(name: str, data: Mapping[str, str]) -> Dict[str, str]:
    if not isinstance(name, str) or not name:
        raise ParameterError('metadata name', name, 'a non-empty string')
    checked = {}
    for key, value in dict(data).items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise ParameterError(f'metadata[{key!r}]', value, 'string keys and string values')
        checked[key] = value
    return checked


class BagWriter:
    """Writes an MCAP bag in the rosbag2 layout (see the module docstring).

    Use as a context manager or call :meth:`close`; a file that is not closed (a killed
    process) keeps every chunk written so far, readable with ``read_bag``.

    Args:
        path: The ``.mcap`` file to create.
        overwrite: Replace an existing file; otherwise an existing path is refused.
        chunk_size: Write a chunk once it holds this many bytes of message records [bytes].
        max_chunk_interval: Write a chunk once its oldest message is this old [s] (> 0).
        metadata: Key/value strings stored in a Metadata record named ``metadata_name``.
        metadata_name: Name of that Metadata record.
        schema_builder: Where the ``ros2msg`` schemas come from; None for the default paths.
        clock: Monotonic clock [s] used for the time bound (injectable for tests).

    Raises:
        ParameterError: The path exists (without ``overwrite``) or cannot be created, or an
            option is out of range.
    """

    path: Path
    chunk_size: int
    max_chunk_interval: float

    def __init__(self, path: Union[str, os.PathLike], *, overwrite: bool = False,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 max_chunk_interval: float = DEFAULT_MAX_CHUNK_INTERVAL,
                 metadata: Optional[Mapping[str, str]] = None,
                 metadata_name: str = METADATA_NAME,
                 schema_builder: Optional[SchemaBuilder] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not isinstance(chunk_size, int) or isinstance(chunk_size, bool) or chunk_size < 1:
            raise ParameterError('chunk_size', chunk_size, 'an integer >= 1 [bytes]')
        if not isinstance(max_chunk_interval, (int, float)) or not max_chunk_interval > 0:
            raise ParameterError('max_chunk_interval', max_chunk_interval, 'a number > 0 [s]')
        user_metadata = _check_metadata(metadata_name, metadata or {})
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.max_chunk_interval = float(max_chunk_interval)
        self._clock = clock
        self._schemas = schema_builder if schema_builder is not None else SchemaBuilder()
        self._file = self._open(self.path, overwrite)
        self._mcap = Writer(self._file, chunk_size=2 ** 62,  # chunks are cut here, not by mcap
                            compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                            use_chunking=True, use_statistics=True, use_summary_offsets=True)
        self._mcap.start(profile=PROFILE,
                         library=f'almega_fto_ros/{__version__} ({LIBRARY_IDENTIFIER})')
        self._schema_ids: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._types: Dict[str, str] = {}
        self._stamped: Dict[int, bool] = {}
        self._counts: Dict[int, int] = {}
        self._chunk_bytes = 0
        self._chunk_messages = 0
        self._chunk_started = 0.0
        self._chunks = 0
        self._messages = 0
        self._closed = False
        self.add_metadata(metadata_name, user_metadata)

    @staticmethod
    def _open(path: Path, overwrite: bool) -> BinaryIO:
        if path.is_dir():
            raise ParameterError('path', str(path), 'a file path, not a directory')
        try:
            return open(path, 'wb' if overwrite else 'xb')
        except FileExistsError:
            raise ParameterError('path', str(path), 'a file that does not exist yet '
                                 '(pass overwrite=True to replace it)') from None
        except OSError as exc:
            raise ParameterError('path', str(path),
                                 f'a file that can be created ({exc.strerror})') from None

    # -- topics ------------------------------------------------------------------------------

    def add_topic(self, topic: str, type_name: str,
                  offered_qos: Iterable[OfferedQos] = (), type_hash: str = '',
                  schema: Optional[MessageSchema] = None) -> int:
        """Register a topic (one channel; one schema per message type) and return its id.

        Args:
            topic: Topic name, e.g. ``/joint_states``.
            type_name: Message type, ``pkg/msg/Type``.
            offered_qos: The QoS each publisher on the topic offers (``offered_qos_profiles``).
            type_hash: The type's ``RIHS01_...`` hash (``topic_type_hash``); may be empty.
            schema: The type's schema; None to build it from the installed .msg files.

        Returns:
            The channel id to pass to :meth:`write_channel`.

        Raises:
            ParameterError: The topic is registered already with another type.
            SchemaError: The type's definition cannot be found.
            RuntimeError: The writer is closed.
        """
        self._check_open()
        existing = self._channels.get(topic)
        if existing is not None:
            if self._types[topic] != type_name:
                raise ParameterError(f'topic {topic}', type_name,
                                     f'its first type {self._types[topic]}')
            return existing
        if schema is None:
            schema = self._schemas.schema(type_name)
        schema_id = self._schema_ids.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(name=type_name, encoding=SCHEMA_ENCODING,
                                                   data=schema.text.encode('utf-8'))
            self._schema_ids[type_name] = schema_id
        metadata = {'offered_qos_profiles': offered_qos_yaml(list(offered_qos)),
                    'topic_type_hash': type_hash}
        channel_id = self._mcap.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                 schema_id=schema_id, metadata=metadata)
        self._channels[topic] = channel_id
        self._types[topic] = type_name
        self._stamped[channel_id] = schema.header_first
        self._counts[channel_id] = 0
        return channel_id

    def channel_id(self, topic: str) -> Optional[int]:
        """Return the channel id of a registered topic, or None."""
        return self._channels.get(topic)

    # -- messages ----------------------------------------------------------------------------

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Append one serialized message of a registered topic (see :meth:`write_channel`).

        Raises:
            KeyError: The topic is not registered.
        """
        self.write_channel(self._channels[topic], data, log_time_ns, publish_time_ns, sequence)

    def write_channel(self, channel_id: int, data: bytes, log_time_ns: int,
                      publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Append one serialized message (CDR bytes exactly as received) to the current chunk.

        Args:
            channel_id: From :meth:`add_topic`.
            data: The CDR payload, with its 4-byte encapsulation header.
            log_time_ns: Receive time [ns].
            publish_time_ns: Publish/source time [ns] for types without a header (None: use
                the receive time). Stamped types use their ``header.stamp``.
            sequence: Publisher sequence number (uint32; wraps).

        Raises:
            RuntimeError: The writer is closed.
        """
        if self._closed:
            raise RuntimeError(f'BagWriter({self.path}) is closed')
        publish = None
        if self._stamped[channel_id]:
            publish = header_stamp_ns(data)
        if publish is None:
            publish = publish_time_ns if publish_time_ns else log_time_ns
        self._mcap.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                               publish_time=publish, sequence=sequence & 0xFFFFFFFF)
        self._counts[channel_id] += 1
        self._messages += 1
        if self._chunk_messages == 0:
            self._chunk_started = self._clock()
        self._chunk_messages += 1
        self._chunk_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        if (self._chunk_bytes >= self.chunk_size
                or self._clock() - self._chunk_started >= self.max_chunk_interval):
            self.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record (between chunks; indexed in the summary).

        Args:
            name: Record name.
            data: Key/value strings.

        Raises:
            ParameterError: A key or value is not a string, or the name is empty.
            RuntimeError: The writer is closed.
        """
        self._check_open()
        self._mcap.add_metadata(name, _check_metadata(name, data))
        self._file.flush()

    # -- chunks and closing ------------------------------------------------------------------

    def flush(self) -> None:
        """Write the current chunk (if it holds messages) and flush the file to the OS."""
        self._check_open()
        if self._chunk_messages:
            self._chunks += 1
        self._mcap.flush()
        self._chunk_bytes = 0
        self._chunk_messages = 0

    def flush_if_due(self) -> bool:
        """Write the current chunk if its oldest message is ``max_chunk_interval`` old.

        Returns:
            True when a chunk was written.
        """
        if (self._closed or not self._chunk_messages
                or self._clock() - self._chunk_started < self.max_chunk_interval):
            return False
        self.flush()
        return True

    def close(self) -> None:
        """Write the last chunk, the summary (statistics, indexes) and the footer; close the file.

        Calling it again does nothing.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self._chunk_messages:
                self._chunks += 1
            self._mcap.finish()
        finally:
            self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f'BagWriter({self.path}) is closed')

    def __enter__(self) -> 'BagWriter':
        """Return the writer."""
        return self

    def __exit__(self, *exc_info) -> None:
        """Close the writer."""
        self.close()

    # -- counts ------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._messages

    @property
    def chunk_count(self) -> int:
        """Chunks written so far (including the one :meth:`close` writes)."""
        return self._chunks

    def topic_counts(self) -> Dict[str, int]:
        """Return ``{topic: messages written}`` for every registered topic."""
        return {topic: self._counts[cid] for topic, cid in self._channels.items()}

    def topic_types(self) -> Dict[str, str]:
        """Return ``{topic: message type}`` for every registered topic."""
        return dict(self._types)
