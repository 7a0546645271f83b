"""A bag's files and their decoded messages: the layer under :mod:`.samples` and :mod:`.contents`.

- :func:`bag_files`: the MCAP file(s) of a bag (a file, or a rosbag2 directory in order);
  :func:`summary_counts`: messages per topic from the files' summaries;
- :func:`iter_messages` / :func:`_read_files`: the messages of some topics, decoded channel by
  channel (:class:`_ChannelDecoder`: the fast plain-CDR paths of :mod:`.cdr`, else
  mcap-ros2-support). A truncated bag (killed recorder) is read up to its last complete
  chunk; :class:`~.reader.ReadStats` says how much was recovered;
- :class:`JointMap`: JointState arrays mapped by ``name`` to a fixed joint order, never by
  order: a driver's message may carry more joints (a gripper) in any order. A message without
  names is taken positionally when its arrays have exactly one value per joint;
- :func:`progress`: a ``tqdm`` bar on stderr, shown on a terminal (or when forced).

The system's topic names and :class:`SampleError` are defined here too.
"""

import os
from pathlib import Path
import re
import struct
import sys
from typing import (Any, Callable, Container, Dict, Iterator, List, NamedTuple, Optional,
                    Sequence, TextIO, Tuple, Union)

from mcap.records import Channel, Message, Schema
import numpy as np
from tqdm import tqdm
import yaml

from .cdr import (BOOL, decode_bool, decode_float64_multi_array, FLOAT64_MULTI_ARRAY,
                  is_plain_cdr, JOINT_STATE, JointStateDecoder, JointStateMsg, NS)
from .reader import _records, _stream, BagError, ReadStats, take_record

STATES = '/joint_states'
TRUTH = '/almega_sim/true_disturbance'
ESTIMATES = '/fto_observer/external_joint_torques'
COLLISION = '/fto_observer/collision'
WRENCH = '/fto_observer/external_wrench'
COMMANDS = '/effort_controller/commands'


class SampleError(BagError):
    """A bag that gives no samples: a topic or joints missing, or no usable sample."""


class PayloadError(BagError):
    """One payload of a decodable channel does not decode (a malformed message: truncated,
    or not of the channel's type); the readers of samples set it aside and count it."""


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


# -- decoded messages ---------------------------------------------------------------------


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
            fast = JointStateDecoder()
        elif ros2 and self.type_name == FLOAT64_MULTI_ARRAY:
            fast = decode_float64_multi_array
        elif ros2 and self.type_name == BOOL:
            fast = decode_bool
        self.fast = fast
        self._generic: Optional[Callable[[bytes], Any]] = None

    def _generic_decoder(self) -> Callable[[bytes], Any]:
        if self._generic is None:
            from mcap_ros2.decoder import DecoderFactory  # the bag readers' only; nodes lack it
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
            PayloadError: The payload cannot be decoded.
            BagError: The channel's schema or encoding cannot be decoded at all.
        """
        if self.fast is not None and is_plain_cdr(data):
            try:
                return self.fast(data)
            except (struct.error, ValueError, IndexError, UnicodeDecodeError):
                pass  # the generic decoder says what is wrong
        try:
            msg = self._generic_decoder()(data)
        except BagError:
            raise
        except Exception as exc:  # the decoder raises assorted errors
            raise PayloadError(f'{self.path}: cannot decode a message on {self.channel.topic} '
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
    bool; other types the message of mcap-ros2-support. Stops quietly at a truncation. A
    payload that does not decode (:class:`PayloadError`: the recorder records what the wire
    carried) is left out and counted in ``stats.malformed`` under its topic.

    Args:
        path: The ``.mcap`` file.
        topics: The topics to decode.
        stats: Filled in as reading proceeds (as :func:`~.reader.read_bag` fills it).
        expected: ``{topic: type}`` the topics must have (``pkg/msg/Type``).

    Yields:
        :class:`RawMessage` tuples.

    Raises:
        BagError: Not an MCAP bag, a channel whose schema or encoding cannot be decoded, or a
            topic of another type than ``expected``.
    """
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path} is not a file')
    wanted = set(topics)
    expected = expected or {}
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    decoders: Dict[int, Optional[_ChannelDecoder]] = {}
    unwanted: set = set()         # channels not decoded: the reader skips their messages
    with open(path, 'rb') as stream:
        for record in _records(_stream(stream), stats, path, unwanted):
            if isinstance(record, Message):
                decoder = decoders.get(record.channel_id, False)
                if decoder is False:
                    decoder = channel_decoder(path, record.channel_id, channels, schemas,
                                              wanted, expected)
                    decoders[record.channel_id] = decoder
                    if decoder is None:
                        unwanted.add(record.channel_id)
                if decoder is None:
                    continue
                try:
                    value = decoder(record.data)
                except PayloadError:
                    topic = decoder.channel.topic
                    stats.malformed[topic] = stats.malformed.get(topic, 0) + 1
                    continue
                stats.messages += 1
                yield RawMessage(decoder.channel.topic, record.log_time, value)
            else:
                take_record(record, channels, schemas, stats)


def channel_decoder(path: Path, channel_id: int, channels: Dict[int, Channel],
                    schemas: Dict[int, Schema], wanted: Container[str],
                    expected: Dict[str, str]) -> Optional[_ChannelDecoder]:
    """Return the decoder of a channel at its first message (None: a topic not wanted).

    Raises:
        BagError: The channel is unknown (no Channel record before its message).
        SampleError: Its topic has another type than ``expected`` says.
    """
    channel = channels.get(channel_id)
    if channel is None:
        raise BagError(f'{path}: message on unknown channel {channel_id}')
    if channel.topic not in wanted:
        return None
    decoder = _ChannelDecoder(path, channel, schemas.get(channel.schema_id))
    want = expected.get(channel.topic)
    if want and decoder.type_name != want:
        raise SampleError(f'{path}: topic {channel.topic} has type '
                          f'{decoder.type_name or "unknown"}, not {want}')
    return decoder


def merge_stats(total: ReadStats, part: ReadStats) -> None:
    """Add one file's read stats to the bag's (complete only if every file is)."""
    total.profile = total.profile or part.profile
    total.messages += part.messages
    total.chunks += part.chunks
    total.complete = total.complete and part.complete
    total.error = total.error or part.error
    total.topics.update(part.topics)
    for topic, count in part.malformed.items():
        total.malformed[topic] = total.malformed.get(topic, 0) + count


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


__all__ = ['COLLISION', 'COMMANDS', 'ESTIMATES', 'JointMap', 'RawMessage', 'STATES',
           'SampleError', 'TRUTH', 'bag_files', 'iter_messages', 'merge_stats', 'progress',
           'summary_counts']
