"""A bag's JointState topics as columns: the read that ``replay``, ``calibrate``, ``tune``,
``identify`` and ``report`` share (through :func:`~.samples.read_joint_stream` and
:func:`~.contents.read_contents`).

:func:`read_columns` reads some topics of a bag's files: the JointState topics as
:class:`JointStateColumns` (per message its stamp, log time and layout; per layout, i.e. name
list and array sizes, its messages' values as one table), the other topics as decoded
messages. Two paths give the same columns:

- the compiled one (the kernel's ``bag`` submodule, C++ headers ``mcap_records.hpp``,
  ``joint_state_cdr.hpp``, ``joint_state_table.hpp``): the chunks are read and decompressed
  here, once each (zstd or lz4, :func:`~.reader.chunk_bytes`), their Schema and Channel records
  parsed here, and the kernel walks their Message records and decodes the plain-CDR
  JointStates into the tables, the names decoded once per layout. Every message it leaves
  (another type, an encoding other than plain CDR, a malformed payload) is decoded here by the
  Python decoders (:class:`~.messages._ChannelDecoder`) and added to the same table in file
  order;
- the Python reference, :func:`~.messages._read_files` (every message decoded by
  :mod:`.cdr`), its JointStates gathered into the same columns
  (:meth:`JointStateColumns.from_messages`). It runs when the kernel is not built or
  ``ALMEGA_FTO_KERNEL=python``; ``test/recording/test_columns.py`` finds both equal on every
  field.

Damage is handled as :func:`~.reader._records` does for both: a truncated or damaged chunk ends
the read of its file before any of its messages, with the reference's error in the stats.
"""

from dataclasses import dataclass
from pathlib import Path
import struct
from typing import Any, Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from mcap.records import Message
from tqdm import tqdm

from .cdr import JOINT_STATE, JointStateDecoder, JointStateMsg
from .messages import (_read_files, BagError, channel_decoder, JointMap, merge_stats,
                       PayloadError, RawMessage)
from .reader import _records, _stream, framed_chunk, FramedChunk, ReadStats, take_record

#: A record's header (opcode, length) and a Message record's fixed fields (MCAP).
_RECORD = struct.Struct('<BQ')
_MESSAGE = struct.Struct('<HIQQ')
_OP_MESSAGE = 0x05


class Layout(NamedTuple):
    """The messages of one layout: one name list and array sizes.

    Attributes:
        names: The joint names (empty: positional).
        counts: ``(positions, velocities, efforts)`` per message.
        rows: The ordinals of its messages in the topic (file order), int64 (M,).
        values: Their values, one row each: position [rad], velocity [rad/s], effort [N·m]
            side by side, float64 (M, sum(counts)).
    """

    names: Tuple[str, ...]
    counts: Tuple[int, int, int]
    rows: np.ndarray
    values: np.ndarray

    def field(self, k: int) -> np.ndarray:
        """Return the values of field ``k`` (0 position, 1 velocity, 2 effort), (M, count)."""
        start = sum(self.counts[:k])
        return self.values[:, start:start + self.counts[k]]


@dataclass
class JointStateColumns:
    """The JointStates of one topic, N messages in file order (see the module docstring).

    Attributes:
        stamp_ns: ``header.stamp`` [ns], int64 (N,).
        log_ns: Receive time [ns], int64 (N,).
        layout: Each message's layout (an index into ``layouts``), int32 (N,).
        layouts: The layouts, in the order they first appear.
    """

    stamp_ns: np.ndarray
    log_ns: np.ndarray
    layout: np.ndarray
    layouts: List[Layout]

    def __len__(self) -> int:
        """Return the number of messages."""
        return int(self.stamp_ns.size)

    @classmethod
    def from_messages(cls, messages: Sequence[Tuple[int, JointStateMsg]]) -> 'JointStateColumns':
        """Gather decoded messages ``(log time [ns], message)`` (the Python reference)."""
        groups: Dict[tuple, List[int]] = {}
        ids: Dict[tuple, int] = {}
        layout = np.zeros(len(messages), dtype=np.int32)
        for i, (_, m) in enumerate(messages):
            key = (m.name, m.position.size, m.velocity.size, m.effort.size)
            layout[i] = ids.setdefault(key, len(ids))
            groups.setdefault(key, []).append(i)
        layouts = []
        for (names, *counts), members in groups.items():
            values = np.hstack([np.stack([getattr(messages[i][1], f) for i in members])
                                for f in ('position', 'velocity', 'effort')]).astype(float)
            layouts.append(Layout(tuple(names), tuple(int(c) for c in counts),
                                  np.array(members, dtype=np.int64), values))
        return cls(np.array([m.stamp_ns for _, m in messages], dtype=np.int64),
                   np.array([t for t, _ in messages], dtype=np.int64), layout, layouts)

    @classmethod
    def from_table(cls, table: Dict[str, Any]) -> 'JointStateColumns':
        """Wrap a kernel table (``_kernel.bag.BagColumns.table``)."""
        return cls(table['stamp_ns'], table['log_ns'], table['layout'],
                   [Layout(tuple(n), tuple(c), r, v) for n, c, r, v in table['layouts']])

    def first_names(self) -> Optional[Tuple[str, ...]]:
        """Return the names of the first message that has names (None: none has)."""
        named = [(int(lay.rows[0]), lay.names) for lay in self.layouts if lay.names]
        return min(named)[1] if named else None

    def distinct_names(self) -> List[Tuple[str, ...]]:
        """Return the distinct name lists, in the order they first appear."""
        return list(dict.fromkeys(lay.names for lay in self.layouts))

    def take(self, joints: JointMap, k: int) -> Tuple[np.ndarray, np.ndarray]:
        """Return field ``k`` of every message in ``joints``' order, as
        :meth:`JointMap.take` gives it message by message (mapped once per layout).

        Returns:
            ``(ok, values)``: whether the message names every joint with an array of the
            right length, bool (N,); the values, float64 (N, n) (NaN where not ok).
        """
        n = len(joints.names)
        ok = np.zeros(len(self), dtype=bool)
        out = np.full((len(self), n), np.nan)
        for lay in self.layouts:
            count = lay.counts[k]
            if lay.names and count != len(lay.names):
                continue
            index = joints.index(lay.names)
            if index is None or (not lay.names and count != n):
                continue
            ok[lay.rows] = True
            out[lay.rows] = lay.field(k)[:, index]
        return ok, out


def _compiled_bag() -> Any:
    """Return the kernel's ``bag`` submodule, or None (not built, or the Python path is
    selected: ``ALMEGA_FTO_KERNEL=python``)."""
    from ..core.estimation import kernel
    module = kernel.extension()
    return None if module is None else module.bag


def read_columns(files: Sequence[Path], topics: Sequence[str], bar: Optional[tqdm],
                 expected: Dict[str, str], compiled: Optional[bool] = None
                 ) -> Tuple[Dict[str, JointStateColumns], List[RawMessage], ReadStats,
                            Dict[str, Dict[str, str]]]:
    """Read ``topics`` of a bag's files: those ``expected`` to be JointStates as columns.

    Args:
        files: The bag's MCAP files, in order.
        topics: The topics to read.
        bar: Advanced by the number of messages read, if given.
        expected: ``{topic: type}`` the topics must have (``pkg/msg/Type``); the topics of
            type ``sensor_msgs/msg/JointState`` are read as columns.
        compiled: True: the kernel's read (an error when it is not built); False: the Python
            reference; None: the kernel's when it is available.

    Returns:
        ``(columns per JointState topic read, the other topics' messages in file order, the
        merged stats, the metadata)``.

    Raises:
        BagError: Not an MCAP bag, or a payload that cannot be decoded.
        SampleError: A topic of another type than ``expected``.
    """
    tables = [t for t in topics if expected.get(t) == JOINT_STATE]
    bag = _compiled_bag() if compiled is not False else None
    if compiled and bag is None:
        raise BagError('the compiled bag read is not available (kernel not built, or '
                       'ALMEGA_FTO_KERNEL=python)')
    if bag is None:
        messages, stats, metadata = _read_files(files, topics, bar, expected)
        gathered: Dict[str, List[Tuple[int, JointStateMsg]]] = {t: [] for t in tables}
        others = []
        for m in messages:
            if m.topic in gathered:
                gathered[m.topic].append((m.log_time_ns, m.value))
            else:
                others.append(m)
        return ({t: JointStateColumns.from_messages(v) for t, v in gathered.items() if v},
                others, stats, metadata)
    columns = bag.BagColumns()
    table_of = {t: columns.add_table() for t in tables}
    stats = ReadStats(complete=True)
    metadata: Dict[str, Dict[str, str]] = {}
    others: List[RawMessage] = []
    for path in files:
        part = ReadStats()
        try:
            _CompiledFile(path, topics, expected, bag, columns, table_of, others,
                          bar).read(part)
        finally:
            merge_stats(stats, part)
            for name, record in part.metadata.items():
                metadata.setdefault(name, record)
    out = {}
    for topic, index in table_of.items():
        table = JointStateColumns.from_table(columns.table(index))
        if len(table):
            out[topic] = table
    return out, others, stats, metadata


class _CompiledFile:
    """The compiled read of one file: as :func:`~.messages.iter_messages`, the chunks' message
    records walked and their JointStates decoded by the kernel."""

    def __init__(self, path: Path, topics: Sequence[str], expected: Dict[str, str], bag: Any,
                 columns: Any, table_of: Dict[str, int], others: List[RawMessage],
                 bar: Optional[tqdm]) -> None:
        self.path = Path(path)
        self.wanted = set(topics)
        self.expected = expected
        self.bag, self.columns, self.table_of = bag, columns, table_of
        self.others = others
        self.bar = bar
        self.schemas: Dict[int, Any] = {}
        self.channels: Dict[int, Any] = {}
        self.decoders: Dict[int, Any] = {}
        self.stats = ReadStats()

    def read(self, stats: ReadStats) -> None:
        """Read the file into the tables and ``others``; fill ``stats``."""
        if not self.path.is_file():
            raise BagError(f'{self.path} is not a file')
        self.stats = stats
        self.columns.clear_channels()       # this file's channel ids are its own
        framing = self.bag.framing

        def split(chunk, _skip):
            return framed_chunk(chunk, framing)

        with open(self.path, 'rb') as stream:
            for record in _records(_stream(stream), stats, self.path, (), split):
                if isinstance(record, FramedChunk):
                    done = self._chunk(record)
                elif isinstance(record, Message):
                    done = self._message(record.channel_id, record.log_time, record.data)
                else:
                    take_record(record, self.channels, self.schemas, stats)
                    continue
                stats.messages += done
                if self.bar is not None and done:
                    self.bar.update(done)

    def _chunk(self, chunk: FramedChunk) -> int:
        """Read a chunk's messages (the kernel) and records (here); return the messages."""
        data, pos, done = chunk.data, 0, 0
        run = self.columns.run
        for record, body, end in chunk.others + [(None, len(data) + 9, len(data))]:
            stop = body - 9
            while True:
                pos, decoded = run(data, pos, stop)
                done += decoded
                if pos >= stop:
                    break
                opcode, length = _RECORD.unpack_from(data, pos)
                at, pos = pos + 9, pos + 9 + length
                if opcode == _OP_MESSAGE:
                    channel_id, _, log_time, _ = _MESSAGE.unpack_from(data, at)
                    done += self._message(channel_id, log_time, data[at + 22:pos])
            if record is not None:
                take_record(record, self.channels, self.schemas, self.stats)
            pos = end
        return done

    def _message(self, channel_id: int, log_time: int, payload: bytes) -> int:
        """Decode a message the kernel left (or one outside a chunk); return 1 if it was
        read, 0 if its topic is not wanted."""
        decoder = self.decoders.get(channel_id, False)
        action = self.bag.ChannelAction
        if decoder is False:
            decoder = channel_decoder(self.path, channel_id, self.channels, self.schemas,
                                      self.wanted, self.expected)
            self.decoders[channel_id] = decoder
            topic = decoder.channel.topic if decoder is not None else None
            if decoder is None:
                self.columns.set_channel(channel_id, action.skip)
            elif topic in self.table_of and isinstance(decoder.fast, JointStateDecoder):
                self.columns.set_channel(channel_id, action.table, self.table_of[topic])
            else:
                self.columns.set_channel(channel_id, action.caller)
        if decoder is None:
            return 0
        topic = decoder.channel.topic
        table = self.table_of.get(topic)
        try:
            if table is None:
                self.others.append(RawMessage(topic, log_time, decoder(payload)))
            elif not (isinstance(decoder.fast, JointStateDecoder)
                      and self.columns.add_payload(table, payload, log_time)):
                m = decoder(payload)
                self.columns.add_decoded(table, m.stamp_ns, log_time, list(m.name),
                                         m.position, m.velocity, m.effort)
        except PayloadError:  # left out and counted, as the reference does (iter_messages)
            self.stats.malformed[topic] = self.stats.malformed.get(topic, 0) + 1
            return 0
        return 1


__all__ = ['JointStateColumns', 'Layout', 'read_columns']
