"""From a bag to samples: the one module that reads joint data out of rosbag2 MCAP bags.

Shared by ``report``, ``replay``, ``identify`` and ``calibrate``. Two readers:

- :func:`read_joint_stream`: every ``sensor_msgs/JointState`` of one topic of any rosbag2 MCAP
  bag (ours, rosbag2's, any robot driver's), mapped by joint name to a fixed joint order, with
  the torque from ``effort`` or from a command topic (zero-order hold), validated sample by
  sample, and the simulator's ground truth when the bag has it: a :class:`JointStream`;
- :func:`read_contents` and :func:`align_contents`: the report's series (estimates, ground
  truth, states, collision flags), per stamp, then the samples that have all three.

Joint mapping: every JointState is mapped by ``name`` (:class:`JointMap`), never by order: a
driver's message may carry more joints (a gripper) in any order. A message without names is
taken positionally when its arrays have exactly one value per joint.

Decoding: the CDR payloads of JointState, Float64MultiArray and Bool (plain CDR, either byte
order) are decoded here, straight into numpy arrays; any other encoding or type goes through
mcap-ros2-support's decoder (from the schema in the bag), as :func:`~.reader.read_bag` does. A
truncated bag (killed recorder) is read up to its last complete chunk; :class:`~.reader.ReadStats`
says how much was recovered.

Report alignment (:func:`align_contents`): a sample is scored when the estimate, the ground
truth and the state of its stamp are all in the bag (the observer stamps its outputs with the
stamp of the state they come from). The collision flag (std_msgs/Bool) has no stamp: each
flag is attributed to the latest estimate *received* before it (by ``log_time``), the state it
was computed from: the observer publishes the estimate of a state, then its flag, both before
it can receive the next state. The approximation: the two topics are separate readers, so a
flag that overtakes its estimate in transit is attributed one sample early (one sample late
never), and a flag whose estimate is missing from the bag is attributed to the estimate before
it. Between flags the last value holds; before the first flag the flag is False. Sample times
(:func:`sample_times`): ``k * (1 / rate_hz)`` exactly as the simulator computes them when every
stamp lies on that grid, else the stamps in seconds (relative to the first if wall-clock).

Progress: :func:`progress` gives a ``tqdm`` bar on stderr, shown on a terminal (or when forced).
"""

import bisect
from dataclasses import dataclass, field, replace
import math
import os
from pathlib import Path
import re
import struct
import sys
import time
from typing import (Any, Callable, Dict, Iterator, List, NamedTuple, Optional, Sequence, TextIO,
                    Tuple, Union)

from mcap.records import Channel, Message, Metadata, Schema, Statistics
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from tqdm import tqdm
import yaml

from ..errors import ParameterError
from .reader import _records, _stream, BagError, ReadStats

NS = 1_000_000_000
STATES = '/joint_states'
TRUTH = '/almega_sim/true_disturbance'
ESTIMATES = '/fto_observer/external_joint_torques'
COLLISION = '/fto_observer/collision'
COMMANDS = '/effort_controller/commands'
#: Topics without which the report can score nothing.
REQUIRED = (ESTIMATES, TRUTH, STATES)
#: The topics the report reads.
TOPICS = REQUIRED + (COLLISION,)
#: Stamps later than this are wall-clock times, not simulation time [s].
WALL_CLOCK_STAMP = 1e6
#: :func:`load_contents` shows its progress bar (on a terminal) from this many messages on.
PROGRESS_MIN_MESSAGES = 50_000
#: ``torque`` value of :func:`read_joint_stream` that takes the torque from ``effort``.
EFFORT = 'effort'

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
BOOL = 'std_msgs/msg/Bool'

#: Reasons a JointState sample is skipped (keys of :attr:`JointStream.skipped`), in the order
#: they are checked: a sample is counted once, under the first that applies.
SKIP_MISSING_JOINTS = 'missing joints'
SKIP_DUPLICATE_NAMES = 'duplicate joint names'
SKIP_LENGTHS = 'wrong array lengths'
SKIP_NON_FINITE = 'non-finite values'  # in q, v or effort; later: in the command held
SKIP_NO_COMMAND = 'before the first command'
SKIP_REPEATED = 'repeated stamp'
SKIP_BACKWARDS = 'backwards stamp'


class SampleError(BagError):
    """A bag that gives no samples: a topic or joints missing, or no usable sample."""


# -- files, counts, progress ---------------------------------------------------------------


def bag_files(path: Union[str, os.PathLike]) -> List[Path]:
    """Return the MCAP file(s) of a bag: the file itself, or a rosbag2 directory's files.

    A directory's files come in the order of its ``metadata.yaml`` (``relative_file_paths``),
    else in natural name order (``run_0.mcap``, ``run_1.mcap``, ..., ``run_10.mcap``).

    Args:
        path: A ``.mcap`` file or a rosbag2 bag directory.

    Returns:
        The files to read, in order.

    Raises:
        BagError: The path does not exist, or a directory holds no ``.mcap`` file.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f'{path} does not exist')
    listed: List[Path] = []
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text()) or {}
            names = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths', [])
            listed = [path / n for n in names
                      if str(n).endswith('.mcap') and (path / n).is_file()]
        except (OSError, yaml.YAMLError, AttributeError):
            listed = []
    if not listed:
        def natural(p: Path) -> list:
            return [int(s) if s.isdigit() else s for s in re.split(r'(\d+)', p.name)]
        listed = sorted(path.glob('*.mcap'), key=natural)
    if not listed:
        raise BagError(f'{path} is a directory without .mcap files')
    return listed


def summary_counts(files: Sequence[Path]) -> Tuple[Optional[Dict[str, int]], List[str]]:
    """Return ``({topic: messages}, [topics])`` from the files' summaries (footer only).

    Args:
        files: The bag's MCAP files.

    Returns:
        ``(None, [])`` if any file has no readable summary (truncated, or not a bag: reading
        the data then tells which).
    """
    from mcap.reader import make_reader
    counts: Dict[str, int] = {}
    for path in files:
        try:
            with open(path, 'rb') as f:
                summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001  (mcap raises assorted errors on a bad file)
            return None, []
        if summary is None or summary.statistics is None:
            return None, []
        per_channel = summary.statistics.channel_message_counts
        for cid, channel in summary.channels.items():
            counts[channel.topic] = counts.get(channel.topic, 0) + per_channel.get(cid, 0)
    return counts, sorted(counts)


def progress(total: Optional[int], label: str, enabled: Optional[bool] = None,
             file: Optional[TextIO] = None) -> tqdm:
    """Return a ``tqdm`` progress bar of messages read, on stderr.

    Args:
        total: Expected number of messages (None: unknown; the bar then only counts).
        label: The bar's description.
        enabled: True: always shown; False: never; None: shown when ``file`` is a terminal.
        file: Where to draw it (None: ``sys.stderr``).

    Returns:
        The bar (a disabled one costs nothing); call ``update(n)`` and ``close()``.
    """
    file = sys.stderr if file is None else file
    if enabled is None:
        enabled = bool(getattr(file, 'isatty', lambda: False)())
    return tqdm(total=total or None, desc=label, unit=' msg', unit_scale=True, file=file,
                disable=not enabled, leave=True, dynamic_ncols=True, mininterval=0.25)


# -- fast decoding ---------------------------------------------------------------------------


class JointStateMsg(NamedTuple):
    """A decoded ``sensor_msgs/JointState`` (arrays as read, not yet mapped by name).

    Attributes:
        stamp_ns: ``header.stamp`` [ns].
        name: Joint names.
        position: [rad], as in the message (possibly empty).
        velocity: [rad/s], possibly empty.
        effort: [N·m], possibly empty.
    """

    stamp_ns: int
    name: Tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


_EMPTY = np.zeros(0)
_LE = (struct.Struct('<I'), struct.Struct('<iI'), np.dtype('<f8'))
_BE = (struct.Struct('>I'), struct.Struct('>iI'), np.dtype('>f8'))
#: Second byte of the CDR encapsulation header -> big endian (plain CDR only).
_PLAIN_CDR = {0x00: True, 0x01: False}
_NAMES_CACHE_SIZE = 64


def _align(pos: int, size: int) -> int:
    """Return ``pos`` aligned to ``size`` relative to the payload start (byte 4)."""
    return pos + (-(pos - 4) % size)


def _float64s(data: bytes, pos: int, fmt: tuple) -> Tuple[np.ndarray, int]:
    """Read a ``float64[]`` at ``pos``; return it and the position after it."""
    pos = _align(pos, 4)
    (count,) = fmt[0].unpack_from(data, pos)
    pos += 4
    if not count:
        return _EMPTY, pos
    pos = _align(pos, 8)
    end = pos + 8 * count
    if end > len(data):
        raise ValueError('array past the end of the payload')
    return np.frombuffer(data, fmt[2], count, pos), end


def _string(data: bytes, pos: int, fmt: tuple) -> Tuple[str, int]:
    pos = _align(pos, 4)
    (size,) = fmt[0].unpack_from(data, pos)
    pos += 4
    end = pos + size
    if end > len(data):
        raise ValueError('string past the end of the payload')
    return data[pos:end].rstrip(b'\x00').decode('utf-8'), end


class _FastJointState:
    """Decodes plain-CDR JointState payloads; caches the name lists (they rarely change)."""

    def __init__(self) -> None:
        self._names: Dict[bytes, Tuple[str, ...]] = {}

    def __call__(self, data: bytes) -> JointStateMsg:
        """Return the message; raise ValueError or struct.error on a malformed payload."""
        u32, stamp, f8 = _BE if _PLAIN_CDR[data[1]] else _LE
        unpack = u32.unpack_from
        sec, nanosec = stamp.unpack_from(data, 4)
        # Offsets are from the start of the buffer; CDR aligns from byte 4 (after the
        # encapsulation header): to 4 bytes, (pos + 3) & ~3; to 8, ((pos + 3) & ~7) + 4.
        start = pos = (16 + unpack(data, 12)[0] + 3) & ~3  # after header.frame_id
        count = unpack(data, pos)[0]
        pos += 4
        for _ in range(count):  # skip the names; decode them once per distinct list
            pos = (pos + 3) & ~3
            pos += 4 + unpack(data, pos)[0]
        size = len(data)
        if pos > size:
            raise ValueError('names past the end of the payload')
        key = data[start:pos]
        names = self._names.get(key)
        if names is None:
            names_list, at = [], start + 4
            for _ in range(count):
                text, at = _string(data, at, (u32, stamp, f8))
                names_list.append(text)
            names = tuple(names_list)
            if len(self._names) < _NAMES_CACHE_SIZE:
                self._names[key] = names
        arrays = []
        for _ in range(3):  # position, velocity, effort
            pos = (pos + 3) & ~3
            count = unpack(data, pos)[0]
            pos += 4
            if count:
                pos = ((pos + 3) & ~7) + 4
                end = pos + 8 * count
                if end > size:
                    raise ValueError('array past the end of the payload')
                arrays.append(np.frombuffer(data, f8, count, pos))
                pos = end
            else:
                arrays.append(_EMPTY)
        return JointStateMsg(sec * NS + nanosec, names, arrays[0], arrays[1], arrays[2])


def _fast_float64_multi_array(data: bytes) -> np.ndarray:
    fmt = _BE if _PLAIN_CDR[data[1]] else _LE
    u32 = fmt[0]
    (dims,) = u32.unpack_from(data, 4)
    pos = 8
    for _ in range(dims):  # MultiArrayDimension: label, size, stride
        _, pos = _string(data, pos, fmt)
        pos = _align(pos, 4) + 8
    pos = _align(pos, 4) + 4  # data_offset
    values, _ = _float64s(data, pos, fmt)
    return values


def _fast_bool(data: bytes) -> bool:
    if len(data) < 5:
        raise ValueError('payload too short')
    return data[4] != 0


def _from_generic(type_name: str, msg: Any) -> Any:
    """Convert a message decoded by mcap-ros2-support to what the fast decoders return."""
    if type_name == JOINT_STATE:
        stamp = msg.header.stamp
        return JointStateMsg(int(stamp.sec) * NS + int(stamp.nanosec), tuple(msg.name),
                             np.asarray(msg.position, dtype=float),
                             np.asarray(msg.velocity, dtype=float),
                             np.asarray(msg.effort, dtype=float))
    if type_name == FLOAT64_MULTI_ARRAY:
        return np.asarray(msg.data, dtype=float)
    if type_name == BOOL:
        return bool(msg.data)
    return msg


def _type_name(name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else name


class _ChannelDecoder:
    """Decodes one channel's payloads: the fast path for plain CDR, else mcap-ros2-support.

    Args:
        path: The file (for error messages).
        channel: The channel.
        schema: Its schema (None: schemaless, only the generic decoder may know it).
    """

    def __init__(self, path: Path, channel: Channel, schema: Optional[Schema]) -> None:
        self.path = path
        self.channel = channel
        self.schema = schema
        self.type_name = _type_name(schema.name) if schema is not None else ''
        ros2 = (channel.message_encoding == 'cdr' and schema is not None
                and schema.encoding == 'ros2msg')
        fast: Optional[Callable[[bytes], Any]] = None
        if ros2 and self.type_name == JOINT_STATE:
            fast = _FastJointState()
        elif ros2 and self.type_name == FLOAT64_MULTI_ARRAY:
            fast = _fast_float64_multi_array
        elif ros2 and self.type_name == BOOL:
            fast = _fast_bool
        self.fast = fast
        self._generic: Optional[Callable[[bytes], Any]] = None

    def _generic_decoder(self) -> Callable[[bytes], Any]:
        if self._generic is None:
            try:
                decoder = DecoderFactory().decoder_for(self.channel.message_encoding,
                                                       self.schema)
            except Exception as exc:  # mcap_ros2 raises assorted errors on a bad schema
                raise BagError(f'{self.path}: schema of {self.channel.topic} cannot be parsed '
                               f'({type(exc).__name__}: {exc})') from None
            if decoder is None:
                encoding = self.schema.encoding if self.schema is not None else 'none'
                raise BagError(f'{self.path}: topic {self.channel.topic} has message encoding '
                               f'{self.channel.message_encoding!r} and schema encoding '
                               f"{encoding!r}; only 'cdr' with 'ros2msg' can be decoded")
            self._generic = decoder
        return self._generic

    def __call__(self, data: bytes) -> Any:
        """Return the decoded payload.

        Raises:
            BagError: The payload cannot be decoded.
        """
        if self.fast is not None and len(data) >= 4 and data[0] == 0 and data[1] in _PLAIN_CDR:
            try:
                return self.fast(data)
            except (struct.error, ValueError, IndexError, UnicodeDecodeError):
                pass  # the generic decoder says what is wrong
        try:
            msg = self._generic_decoder()(data)
        except BagError:
            raise
        except Exception as exc:  # the decoder raises assorted errors
            raise BagError(f'{self.path}: cannot decode a message on {self.channel.topic} '
                           f'({type(exc).__name__}: {exc})') from None
        return _from_generic(self.type_name, msg)


class RawMessage(NamedTuple):
    """One decoded message: topic, receive time [ns], and the value (see the decoders)."""

    topic: str
    log_time_ns: int
    value: Any


def iter_messages(path: Path, topics: Sequence[str], stats: ReadStats,
                  expected: Optional[Dict[str, str]] = None) -> Iterator[RawMessage]:
    """Yield the messages of ``topics`` of one MCAP file, decoded, in file order.

    JointState gives a :class:`JointStateMsg`, Float64MultiArray its ``data`` array, Bool a
    bool; other types the message of mcap-ros2-support. Stops quietly at a truncation.

    Args:
        path: The ``.mcap`` file.
        topics: The topics to decode.
        stats: Filled in as reading proceeds (as :func:`~.reader.read_bag` fills it).
        expected: ``{topic: type}`` the topics must have (``pkg/msg/Type``).

    Yields:
        :class:`RawMessage` tuples.

    Raises:
        BagError: Not an MCAP bag, a payload that cannot be decoded, or a topic of another
            type than ``expected``.
    """
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path} is not a file')
    wanted = set(topics)
    expected = expected or {}
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    decoders: Dict[int, Optional[_ChannelDecoder]] = {}
    with open(path, 'rb') as stream:
        for record in _records(_stream(stream), stats, path):
            if isinstance(record, Message):
                decoder = decoders.get(record.channel_id, False)
                if decoder is False:
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise BagError(f'{path}: message on unknown channel '
                                       f'{record.channel_id}')
                    decoder = None
                    if channel.topic in wanted:
                        decoder = _ChannelDecoder(path, channel, schemas.get(channel.schema_id))
                        want = expected.get(channel.topic)
                        if want and decoder.type_name != want:
                            raise SampleError(f'{path}: topic {channel.topic} has type '
                                              f'{decoder.type_name or "unknown"}, not {want}')
                    decoders[record.channel_id] = decoder
                if decoder is None:
                    continue
                value = decoder(record.data)
                stats.messages += 1
                yield RawMessage(decoder.channel.topic, record.log_time, value)
            elif isinstance(record, Channel):
                channels[record.id] = record
                schema = schemas.get(record.schema_id)
                stats.topics[record.topic] = schema.name if schema is not None else ''
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Metadata):
                stats.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Statistics):
                stats.statistics = record


def merge_stats(total: ReadStats, part: ReadStats) -> None:
    """Add one file's read stats to the bag's (complete only if every file is)."""
    total.profile = total.profile or part.profile
    total.messages += part.messages
    total.chunks += part.chunks
    total.complete = total.complete and part.complete
    total.error = total.error or part.error
    total.topics.update(part.topics)


def _read_files(files: Sequence[Path], topics: Sequence[str], bar: Optional[tqdm],
                expected: Optional[Dict[str, str]] = None
                ) -> Tuple[List[RawMessage], ReadStats, Dict[str, Dict[str, str]]]:
    """Read the topics of every file; return the messages, the merged stats, the metadata."""
    stats = ReadStats(complete=True)
    metadata: Dict[str, Dict[str, str]] = {}
    messages: List[RawMessage] = []
    pending = 0
    for path in files:
        part = ReadStats()
        try:
            for m in iter_messages(path, topics, part, expected):
                messages.append(m)
                pending += 1
                if bar is not None and pending >= 2048:
                    bar.update(pending)
                    pending = 0
        finally:
            merge_stats(stats, part)
            for name, record in part.metadata.items():
                metadata.setdefault(name, record)
    if bar is not None and pending:
        bar.update(pending)
    return messages, stats, metadata


# -- joint mapping ---------------------------------------------------------------------------


class JointMap:
    """Maps JointState arrays to a fixed joint order by name (index lists cached per names).

    A message's ``name`` may list more joints than the map's, in any order; one without names
    is positional (its arrays must have one value per joint of the map).

    Args:
        names: The joint order.
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self._cache: Dict[Tuple[str, ...], Optional[np.ndarray]] = {}

    def index(self, names: Sequence[str]) -> Optional[np.ndarray]:
        """Return where each joint of the map is in ``names``; None if one is missing.

        Args:
            names: A message's ``name`` (empty: positional, ``0 .. n - 1``).

        Returns:
            Indices into the message's arrays, in the map's joint order.
        """
        key = tuple(names)
        index = self._cache.get(key, False)
        if index is False:
            if not key:
                index = np.arange(len(self.names))
            else:
                try:
                    index = np.array([key.index(j) for j in self.names], dtype=np.intp)
                except ValueError:
                    index = None
            if len(self._cache) < 256:
                self._cache[key] = index
        return index

    def take(self, names: Sequence[str], values: Sequence[float]) -> Optional[np.ndarray]:
        """Return ``values`` in joint order; None if they do not name every joint.

        Args:
            names: The message's ``name`` (empty: positional).
            values: One of its arrays.

        Returns:
            The values of the joints, in joint order, or None (a joint missing, or an array
            whose length is not that of ``names``, or of the map when positional).
        """
        if names and len(values) != len(names):
            return None
        index = self.index(names)
        if index is None or (not names and len(values) != len(self.names)):
            return None
        return np.asarray(values, dtype=float)[index]


# -- the report's series ---------------------------------------------------------------------


@dataclass
class BagContents:
    """The series of a bag, per stamp, before alignment.

    Attributes:
        joint_names: The estimated joints (names of the estimate, else of the state).
        states: ``{stamp [ns]: (q [rad], tau [N·m])}``.
        truth: ``{stamp [ns]: tau_d [N·m]}``.
        estimates: ``{stamp [ns]: tau_hat_d [N·m]}``.
        estimate_log: ``(log_time [ns], stamp [ns])`` of every estimate, in file order.
        flags: ``(log_time [ns], flag)`` of every collision message, in file order.
        counts: Messages read per topic.
        skipped: Messages set aside per reason (unknown joint names, wrong lengths, repeats).
        stats: What the read recovered, summed over the files.
        metadata: The Metadata records of the files.
        seconds: Time spent reading [s].
    """

    joint_names: List[str] = field(default_factory=list)
    states: Dict[int, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    truth: Dict[int, np.ndarray] = field(default_factory=dict)
    estimates: Dict[int, np.ndarray] = field(default_factory=dict)
    estimate_log: List[Tuple[int, int]] = field(default_factory=list)
    flags: List[Tuple[int, bool]] = field(default_factory=list)
    counts: Dict[str, int] = field(default_factory=dict)
    skipped: Dict[str, int] = field(default_factory=dict)
    stats: ReadStats = field(default_factory=ReadStats)
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)
    seconds: float = 0.0


def read_contents(files: Sequence[Path], bar: Optional[tqdm] = None) -> BagContents:
    """Read the estimates, truth, states and collision flags of a bag (the report's topics).

    The joints are those of the first estimate that names them (the observer's joints), else
    of the first named state; every JointState is mapped to them by name.

    Args:
        files: The bag's MCAP files, in order (:func:`bag_files`).
        bar: Advanced by the number of messages read, if given (:func:`progress`).

    Returns:
        The per-stamp series and what the read recovered.

    Raises:
        BagError: A file is not an MCAP bag, or a message cannot be decoded.
    """
    start = time.perf_counter()
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE, ESTIMATES: JOINT_STATE,
                COLLISION: BOOL}
    messages, stats, metadata = _read_files(files, TOPICS, bar, expected)
    out = BagContents(counts={t: 0 for t in TOPICS}, stats=stats, metadata=metadata)
    raw: Dict[str, List[Tuple[int, JointStateMsg]]] = {t: [] for t in REQUIRED}
    for m in messages:
        out.counts[m.topic] += 1
        if m.topic == COLLISION:
            out.flags.append((m.log_time_ns, bool(m.value)))
        else:
            raw[m.topic].append((m.log_time_ns, m.value))
    named = next((list(msg.name) for topic in (ESTIMATES, STATES)
                  for _, msg in raw[topic] if msg.name), None)
    if named is None:
        width = next((len(msg.effort) for topic in REQUIRED for _, msg in raw[topic]), 0)
        named = [f'joint_{i + 1}' for i in range(width)]
    out.joint_names = named
    joints = JointMap(named)

    def skip(reason: str) -> None:
        out.skipped[reason] = out.skipped.get(reason, 0) + 1

    for log_time, msg in raw[ESTIMATES]:
        value = joints.take(msg.name, msg.effort)
        if value is None:
            skip(f'{ESTIMATES}: joint names or effort length')
        elif msg.stamp_ns in out.estimates:
            skip(f'{ESTIMATES}: repeated stamp')
        else:
            out.estimates[msg.stamp_ns] = value
            out.estimate_log.append((log_time, msg.stamp_ns))
    for _, msg in raw[TRUTH]:
        value = joints.take(msg.name, msg.effort)
        if value is None:
            skip(f'{TRUTH}: joint names or effort length')
        else:
            out.truth[msg.stamp_ns] = value
    for _, msg in raw[STATES]:
        q = joints.take(msg.name, msg.position)
        tau = joints.take(msg.name, msg.effort)
        if q is None or tau is None:
            skip(f'{STATES}: joint names, position or effort length')
        else:
            out.states[msg.stamp_ns] = (q, tau)
    out.seconds = time.perf_counter() - start
    return out


def load_contents(path: Union[str, os.PathLike], progress_enabled: Optional[bool] = None,
                  file: Optional[TextIO] = None,
                  label: str = 'reading') -> Tuple[List[Path], BagContents]:
    """Read the report's series of a bag, checking its topics first when it has a summary.

    Args:
        path: A ``.mcap`` file or a rosbag2 directory.
        progress_enabled: True: always show the progress bar; False: never; None: on a
            terminal, for a bag of :data:`PROGRESS_MIN_MESSAGES` messages or more (judged by
            size, ~100 bytes a message, when it has no summary).
        file: Where the bar goes (None: stderr).
        label: The bar's description.

    Returns:
        ``(the bag's files, what they hold)``.

    Raises:
        BagError: Not a bag, or a message cannot be decoded.
        SampleError: A complete bag lacks a topic of :data:`REQUIRED` (before any decoding).
    """
    files = bag_files(path)
    counts, topics = summary_counts(files)
    if counts is not None:  # a complete bag: check the topics before decoding anything
        missing = [t for t in REQUIRED if t not in counts]
        if missing:
            raise SampleError(missing_topics_message(missing, topics))
    total = sum(counts.get(t, 0) for t in TOPICS) if counts is not None else None
    if progress_enabled is None:
        big = (total >= PROGRESS_MIN_MESSAGES if total is not None
               else sum(p.stat().st_size for p in files) >= PROGRESS_MIN_MESSAGES * 100)
        progress_enabled = None if big else False
    bar = progress(total, label, progress_enabled, file=file)
    try:
        return files, read_contents(files, bar)
    finally:
        bar.close()


def missing_topics_message(missing: Sequence[str], present: Sequence[str]) -> str:
    """Return the one-line text of a bag that lacks topics."""
    return (f'the bag lacks the topic(s) {", ".join(missing)} (it has: '
            f'{", ".join(present) or "no topics"})')


def sample_times(stamps_ns: np.ndarray, rate_hz: Optional[float]) -> np.ndarray:
    """Return the sample times [s] of the stamps, as the simulator computes them if possible.

    Args:
        stamps_ns: Sorted stamps [ns].
        rate_hz: The control rate [Hz], if known.

    Returns:
        ``k * (1 / rate_hz)`` when every stamp is ``round(k * dt * 1e9)`` for an integer k
        (the simulator's ``t = k * dt``, bit for bit); else the stamps in seconds, relative to
        the first one if they are wall-clock times.
    """
    if rate_hz:
        dt = 1.0 / rate_hz
        k = np.rint(stamps_ns * (rate_hz / NS)).astype(np.int64)
        t = k * dt
        if np.array_equal(np.rint(t * NS).astype(np.int64), stamps_ns):
            return t
    t = stamps_ns.astype(float) / NS
    if t.size and t[0] > WALL_CLOCK_STAMP:
        t = (stamps_ns - stamps_ns[0]).astype(float) / NS
    return t


def collision_at(stamps_ns: np.ndarray, estimate_log: Sequence[Tuple[int, int]],
                 flags: Sequence[Tuple[int, bool]]) -> np.ndarray:
    """Return the collision flag at each stamp, each flag attributed by receive order.

    A flag belongs to the latest estimate received before it (``log_time``); between flags the
    last value holds, before the first one the flag is False (see the module docstring for
    the approximation).

    Args:
        stamps_ns: The sorted sample stamps [ns].
        estimate_log: ``(log_time [ns], stamp [ns])`` of every estimate.
        flags: ``(log_time [ns], value)`` of every flag.

    Returns:
        The flag per stamp, shape (N,).
    """
    received = sorted(estimate_log)
    times = [lt for lt, _ in received]
    at_stamp: Dict[int, bool] = {}
    for log_time, value in flags:
        i = bisect.bisect_right(times, log_time) - 1
        if i >= 0:
            at_stamp[received[i][1]] = value  # later flags of the same estimate win
    every = sorted({s for _, s in received} | set(int(s) for s in stamps_ns))
    held, current = {}, False
    for s in every:
        current = at_stamp.get(s, current)
        held[s] = current
    return np.array([held[int(s)] for s in stamps_ns], dtype=bool)


@dataclass
class AlignedSamples:
    """The report's samples: those whose stamp has an estimate, a truth and a state.

    Attributes:
        joint_names: The joints.
        stamps_ns: Sample stamps [ns], sorted, (N,).
        q: Measured positions [rad], (N, n).
        tau: Applied torques [N·m], (N, n).
        tau_d: True disturbance [N·m], (N, n).
        tau_hat: The primary observer's estimate [N·m], (N, n).
        collision: Collision flag, (N,); None without collision messages.
        unmatched: Per topic, messages without a partner of the same stamp on the others.
    """

    joint_names: List[str]
    stamps_ns: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    tau_d: np.ndarray
    tau_hat: np.ndarray
    collision: Optional[np.ndarray]
    unmatched: Dict[str, int]


def check_topics(contents: BagContents) -> None:
    """Raise unless the bag had every topic of :data:`REQUIRED`.

    Raises:
        SampleError: Naming the missing topics and those the bag has.
    """
    missing = [t for t in REQUIRED if t not in contents.stats.topics]
    if missing:
        raise SampleError(missing_topics_message(missing, sorted(contents.stats.topics)))


def align_contents(contents: BagContents) -> AlignedSamples:
    """Align the report's series by stamp (see the module docstring).

    Args:
        contents: From :func:`read_contents`.

    Returns:
        The samples that have all three series.

    Raises:
        SampleError: A required topic is missing, or no stamp has all three series.
    """
    check_topics(contents)
    series = {ESTIMATES: contents.estimates, TRUTH: contents.truth, STATES: contents.states}
    common = set(contents.estimates) & set(contents.truth) & set(contents.states)
    if not common:
        counts = ', '.join(f'{t} {len(s)}' for t, s in series.items())
        raise SampleError(f'no sample has an estimate, a ground truth and a state with the '
                          f'same stamp (messages read: {counts})')
    stamps = np.array(sorted(common), dtype=np.int64)
    return AlignedSamples(
        joint_names=list(contents.joint_names), stamps_ns=stamps,
        q=np.array([contents.states[s][0] for s in stamps]),
        tau=np.array([contents.states[s][1] for s in stamps]),
        tau_d=np.array([contents.truth[s] for s in stamps]),
        tau_hat=np.array([contents.estimates[s] for s in stamps]),
        collision=(collision_at(stamps, contents.estimate_log, contents.flags)
                   if contents.flags else None),
        unmatched={t: len(s) - len(common) for t, s in series.items()})


# -- the joint stream ------------------------------------------------------------------------


_BOUND_RE = re.compile(r'^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%|ms|s)?\s*$')


def parse_time_bound(text: Union[str, float, int], duration: float) -> float:
    """Return a time bound [s from the first sample] given as seconds or as a percentage.

    The rule: a number is seconds, with or without the unit (``12``, ``12s``, ``0.7``: 0.7 s,
    never a fraction, like every other time option of the package); ``ms`` gives milliseconds
    (``1500ms``); a number followed by ``%`` is that percentage of ``duration`` (``70%``:
    0.7 * duration). Bounds are non-negative; a percentage is at most 100.

    Args:
        text: The bound as typed (a float or int is seconds).
        duration: The run's duration [s] (for percentages).

    Returns:
        The bound [s].

    Raises:
        ParameterError: Not of those forms, negative, or a percentage above 100.
    """
    expected = ("seconds ('12', '12s', '1500ms') or a percentage of the duration ('70%'), "
                '>= 0')
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
        if not (math.isfinite(value) and value >= 0):
            raise ParameterError('time bound', text, expected)
        return value
    match = _BOUND_RE.match(str(text))
    if match is None:
        raise ParameterError('time bound', text, expected)
    value, unit = float(match.group(1)), match.group(2)
    if unit == '%':
        if value > 100:
            raise ParameterError('time bound', text, 'a percentage of the duration <= 100%')
        return value / 100.0 * float(duration)
    return value / 1000.0 if unit == 'ms' else value


@dataclass
class JointStream:
    """The JointState samples of one topic of a bag, mapped by name (N samples, n joints).

    Attributes:
        joint_names: The joints, in the order of the arrays' columns.
        stamp_ns: ``header.stamp`` [ns], strictly increasing, int64 (N,).
        t: Sample times [s] (N,): the stamps relative to the first sample read.
        q: Positions [rad] (N, n).
        v: Velocities [rad/s] (N, n); NaN rows for messages without velocity.
        effort: The torque [N·m] (N, n): ``JointState.effort``, or the command held.
        has_velocity: True when every sample carries a velocity.
        truth: The ground truth tau_d [N·m] (N, n) aligned by stamp (NaN rows where the truth
            topic has no message of that stamp); None when the bag has no truth topic.
        skipped: Samples (and truth or command messages) set aside, per reason.
        counts: Messages read per topic.
        stats: What the read recovered (messages, chunks, complete, topics, ...).
        metadata: The bag's Metadata records, ``{name: {key: value}}``.
        topic: The JointState topic.
        torque: Where ``effort`` comes from: ``'effort'`` or the command topic.
        path: The bag.
    """

    joint_names: List[str]
    stamp_ns: np.ndarray
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray
    has_velocity: bool
    truth: Optional[np.ndarray]
    skipped: Dict[str, int]
    counts: Dict[str, int]
    stats: ReadStats
    metadata: Dict[str, Dict[str, str]]
    topic: str = STATES
    torque: str = EFFORT
    path: str = ''

    def __len__(self) -> int:
        """Return the number of samples."""
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """The time the samples span [s] (0 for fewer than two)."""
        return float(self.t[-1] - self.t[0]) if self.t.size > 1 else 0.0

    def select(self, t_from: Union[str, float, None] = None,
               t_to: Union[str, float, None] = None) -> 'JointStream':
        """Return the samples with ``t_from <= t <= t_to`` (same time base, ``t`` unchanged).

        Args:
            t_from: First time kept: seconds or a percentage of the duration, see
                :func:`parse_time_bound` (``'70%'``, ``'12s'``, ``12.0``); None: from the start.
            t_to: Last time kept, likewise; None: to the end.

        Returns:
            A new stream (arrays copied; counts, skips, stats and metadata shared).

        Raises:
            ParameterError: A bound cannot be parsed, or ``t_from`` is after ``t_to``.
            SampleError: No sample in the interval.
        """
        t0 = float(self.t[0]) if self.t.size else 0.0
        lo = -math.inf if t_from is None else t0 + parse_time_bound(t_from, self.duration)
        hi = math.inf if t_to is None else t0 + parse_time_bound(t_to, self.duration)
        if lo > hi:
            raise ParameterError('time bounds', (t_from, t_to), 'from <= to')
        keep = (self.t >= lo) & (self.t <= hi)
        if not keep.any():
            raise SampleError(f'{self.path}: no sample between {t_from} and {t_to} (the samples '
                              f'span t = {t0:g} .. {t0 + self.duration:g} s)')
        return replace(self, stamp_ns=self.stamp_ns[keep], t=self.t[keep], q=self.q[keep],
                       v=self.v[keep], effort=self.effort[keep],
                       truth=None if self.truth is None else self.truth[keep])


def _add(skipped: Dict[str, int], reason: str, count: int = 1) -> None:
    if count:
        skipped[reason] = skipped.get(reason, 0) + int(count)


def _map_states(msgs: List[JointStateMsg], joints: JointMap, need_effort: bool,
                skipped: Dict[str, int]) -> Tuple[np.ndarray, ...]:
    """Map the state messages by name and check them; return the rows kept, in file order.

    Returns:
        ``(message index, q, v, effort or None, has velocity)`` of the messages kept.
    """
    n = len(joints.names)
    groups: Dict[tuple, List[int]] = {}
    for i, m in enumerate(msgs):
        key = (m.name, m.position.size, m.velocity.size, m.effort.size)
        groups.setdefault(key, []).append(i)
    rows, qs, vs, es, hv = [], [], [], [], []
    for (names, n_pos, n_vel, n_eff), members in groups.items():
        index = joints.index(names)
        width = len(names) if names else n
        if index is None:
            _add(skipped, SKIP_MISSING_JOINTS, len(members))
            continue
        if len(set(names)) != len(names):
            _add(skipped, SKIP_DUPLICATE_NAMES, len(members))
            continue
        if n_pos != width or n_vel not in (0, width) or (need_effort and n_eff != width):
            _add(skipped, SKIP_LENGTHS, len(members))
            continue
        members_arr = np.array(members, dtype=np.intp)
        q = np.stack([msgs[i].position for i in members])[:, index].astype(float)
        if n_vel:
            v = np.stack([msgs[i].velocity for i in members])[:, index].astype(float)
        else:
            v = np.full((len(members), n), np.nan)
        e = (np.stack([msgs[i].effort for i in members])[:, index].astype(float)
             if need_effort else np.zeros((len(members), n)))
        ok = np.isfinite(q).all(axis=1) & np.isfinite(e).all(axis=1)
        if n_vel:
            ok &= np.isfinite(v).all(axis=1)
        _add(skipped, SKIP_NON_FINITE, int((~ok).sum()))
        rows.append(members_arr[ok])
        qs.append(q[ok])
        vs.append(v[ok])
        es.append(e[ok])
        hv.append(np.full(int(ok.sum()), bool(n_vel)))
    if not rows:
        empty = np.zeros((0, n))
        return np.zeros(0, dtype=np.intp), empty, empty, empty, np.zeros(0, dtype=bool)
    order = np.argsort(np.concatenate(rows), kind='stable')
    return tuple(np.concatenate(a)[order] for a in (rows, qs, vs, es, hv))


def read_joint_stream(path: Union[str, os.PathLike], topic: str = STATES,
                      joints: Optional[Sequence[str]] = None, torque: str = EFFORT,
                      truth_topic: Optional[str] = TRUTH,
                      progress: Optional[bool] = None) -> JointStream:
    """Read every ``sensor_msgs/JointState`` of ``topic`` of a bag as samples.

    Each message is mapped by name to ``joints`` (extra joints, any order; a message without
    names is positional). The torque is ``JointState.effort`` (``torque='effort'``), or the
    commands of a ``std_msgs/Float64MultiArray`` topic (ros2_control's
    ``<controller>/commands``, ``data`` in ``joints`` order), held zero-order: each state gets
    the last command received (by log time) strictly before it.

    A sample is skipped, and counted in ``skipped`` under the first reason that applies, in
    this order (the ``SKIP_*`` keys): a joint missing from its names, a name listed twice, an
    array whose length is not that of the names (velocity may be empty; effort is not read
    with a command topic), a NaN or infinite value in q, v or effort, no command received
    before it, a non-finite command held, a stamp equal to or before that of the last sample
    kept (the stamps of the stream increase strictly). Commands whose length is
    not ``len(joints)`` are set aside (the previous one holds), counted as
    ``'<torque topic>: wrong length'``; truth messages that do not name every joint as
    ``'<truth topic>: missing joints or wrong length'``, a repeated truth stamp as
    ``'<truth topic>: repeated stamp'`` (the first wins).

    Args:
        path: A ``.mcap`` file or a rosbag2 directory (:func:`bag_files`).
        topic: The JointState topic.
        joints: The joints, in the order wanted; None: the names of the first message that has
            names, in its order (or ``joint_1 .. joint_n`` if no message names its joints).
        torque: ``'effort'``, or the command topic.
        truth_topic: The ground-truth topic (JointState, effort = tau_d); None or '' for none.
            ``truth`` is None when the bag lacks it.
        progress: True: always show a progress bar on stderr; False: never; None: on a
            terminal.

    Returns:
        The samples.

    Raises:
        BagError: The path is not a bag, or a message cannot be decoded.
        SampleError: The bag lacks ``topic`` (or the command topic), ``topic`` or the command
            topic has another type, a joint of ``joints`` is in no message, or no sample is
            usable; each a one-line message naming what the bag has.
    """
    files = bag_files(path)
    commands = torque != EFFORT
    wanted = [topic] + ([torque] if commands else [])
    truth_topic = truth_topic or None
    if truth_topic and truth_topic not in wanted:
        wanted.append(truth_topic)
    counts_summary, present = summary_counts(files)

    def lacks(name: str, have: Sequence[str]) -> SampleError:
        return SampleError(f'{path}: no topic {name} in the bag (it has: '
                           f'{", ".join(have) or "no topics"})')

    if counts_summary is not None:
        for name in wanted[:2 if commands else 1]:
            if name not in counts_summary:
                raise lacks(name, present)
    total = (sum(counts_summary.get(t, 0) for t in wanted)
             if counts_summary is not None else None)
    expected = {topic: JOINT_STATE}
    if commands:
        expected[torque] = FLOAT64_MULTI_ARRAY
    if truth_topic:
        expected.setdefault(truth_topic, JOINT_STATE)
    bar = _progress(total, f'reading {Path(path).name}', progress)
    try:
        messages, stats, metadata = _read_files(files, wanted, bar, expected)
    finally:
        bar.close()
    for name in wanted[:2 if commands else 1]:
        if name not in stats.topics:
            raise lacks(name, sorted(stats.topics))
    counts = {t: 0 for t in wanted if t in stats.topics}
    states: List[JointStateMsg] = []
    state_log: List[int] = []
    command_log: List[int] = []
    command_values: List[np.ndarray] = []
    truths: List[JointStateMsg] = []
    for m in messages:
        counts[m.topic] += 1
        if m.topic == topic:
            states.append(m.value)
            state_log.append(m.log_time_ns)
        elif m.topic == torque and commands:
            command_log.append(m.log_time_ns)
            command_values.append(m.value)
        else:
            truths.append(m.value)
    if not states:
        raise SampleError(f'{path}: no message on {topic}')
    seen: Dict[str, None] = {}
    for names in dict.fromkeys(m.name for m in states):  # the distinct name lists
        seen.update(dict.fromkeys(names))
    if joints is None:
        first = next((m.name for m in states if m.name), None)
        width = states[0].position.size
        joint_names = list(first) if first else [f'joint_{i + 1}' for i in range(width)]
    else:
        joint_names = [str(j) for j in joints]
        missing = [j for j in joint_names if j not in seen]
        if missing and seen:
            raise SampleError(f'{path}: {topic} has no joint(s) {", ".join(missing)} (it has: '
                              f'{", ".join(seen)})')
    n = len(joint_names)
    joint_map = JointMap(joint_names)
    skipped: Dict[str, int] = {}
    rows, q, v, effort, has_v = _map_states(states, joint_map, not commands, skipped)
    log = np.asarray(state_log, dtype=np.int64)[rows]
    stamps = np.array([states[i].stamp_ns for i in rows], dtype=np.int64)
    if commands:
        ok = [i for i, c in enumerate(command_values) if c.size == n]
        _add(skipped, f'{torque}: wrong length', len(command_values) - len(ok))
        cmd_log = np.asarray([command_log[i] for i in ok], dtype=np.int64)
        cmd = (np.stack([command_values[i] for i in ok]).astype(float) if ok
               else np.zeros((0, n)))
        order = np.argsort(cmd_log, kind='stable')
        cmd_log, cmd = cmd_log[order], cmd[order]
        held = np.searchsorted(cmd_log, log, side='left') - 1  # last command strictly before
        after = held >= 0
        _add(skipped, SKIP_NO_COMMAND, int((~after).sum()))
        rows, q, v, has_v, log, stamps, held = (a[after] for a in
                                                (rows, q, v, has_v, log, stamps, held))
        effort = cmd[held]
        finite = np.isfinite(effort).all(axis=1)
        _add(skipped, SKIP_NON_FINITE, int((~finite).sum()))
        rows, q, v, has_v, stamps, effort = (a[finite] for a in
                                             (rows, q, v, has_v, stamps, effort))
    keep = np.zeros(stamps.size, dtype=bool)
    last = None
    for i, s in enumerate(stamps.tolist()):
        if last is not None and s <= last:
            _add(skipped, SKIP_REPEATED if s == last else SKIP_BACKWARDS)
        else:
            keep[i] = True
            last = s
    stamps, q, v, effort, has_v = stamps[keep], q[keep], v[keep], effort[keep], has_v[keep]
    if stamps.size == 0:
        why = ', '.join(f'{r} {c}' for r, c in skipped.items()) or 'none'
        raise SampleError(f'{path}: no usable sample on {topic} ({len(states)} messages, '
                          f'joints {joint_names}; skipped: {why})')
    truth = None
    if truth_topic and truth_topic in stats.topics:
        truth = _align_truth(truths, joint_map, stamps, truth_topic, skipped)
    return JointStream(joint_names=joint_names, stamp_ns=stamps,
                       t=(stamps - stamps[0]).astype(float) / NS, q=q, v=v, effort=effort,
                       has_velocity=bool(has_v.all()), truth=truth, skipped=skipped,
                       counts=counts, stats=stats, metadata=metadata, topic=topic,
                       torque=torque, path=str(path))


def _progress(total: Optional[int], label: str, enabled: Optional[bool]) -> tqdm:
    """Return :func:`progress` (whose name a parameter of :func:`read_joint_stream` hides)."""
    return progress(total, label, enabled)


def _align_truth(truths: List[JointStateMsg], joints: JointMap, stamps: np.ndarray,
                 topic: str, skipped: Dict[str, int]) -> np.ndarray:
    """Return the truth effort at each sample stamp (NaN rows where there is none)."""
    by_stamp: Dict[int, np.ndarray] = {}
    for m in truths:
        value = joints.take(m.name, m.effort)
        if value is None:
            _add(skipped, f'{topic}: missing joints or wrong length')
        elif m.stamp_ns in by_stamp:
            _add(skipped, f'{topic}: repeated stamp')
        else:
            by_stamp[m.stamp_ns] = value
    out = np.full((stamps.size, len(joints.names)), np.nan)
    for i, s in enumerate(stamps.tolist()):
        value = by_stamp.get(s)
        if value is not None:
            out[i] = value
    return out


__all__ = ['AlignedSamples', 'BagContents', 'COLLISION', 'COMMANDS', 'ESTIMATES', 'JointMap',
           'JointStateMsg', 'JointStream', 'REQUIRED', 'STATES', 'SampleError', 'TOPICS',
           'TRUTH', 'align_contents', 'bag_files', 'check_topics', 'collision_at',
           'iter_messages', 'load_contents', 'merge_stats', 'missing_topics_message',
           'parse_time_bound', 'progress', 'read_contents', 'read_joint_stream', 'sample_times',
           'summary_counts']
