"""Reading MCAP bags with ``ros2msg`` schemas: ours, or rosbag2's (pure Python, no rclpy).

The reader walks the file sequentially (mcap's streaming reader), so it needs neither the summary
nor the indexes: a bag whose recorder was killed (SIGKILL, power cut) is read up to its last
complete chunk, and :class:`ReadStats` tells how much was recovered. Messages are decoded by
mcap-ros2-support from the schema stored in the bag (no message packages needed), and come in
file order: the order the recorder wrote them, i.e. per topic the order of arrival.
"""

from dataclasses import dataclass, field
import logging
import os
from pathlib import Path
from io import BytesIO
import mmap
import struct
import zlib
from typing import (Any, Callable, Container, Dict, Iterable, Iterator, List, NamedTuple,
                    Optional, Set, Tuple, Union)

from mcap.exceptions import InvalidMagic, McapError
from mcap.data_stream import ReadDataStream
from mcap.records import (Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema,
                          Statistics)
from mcap.stream_reader import CRCValidationError

from ..errors import AlmegaFtoError

_LOG = logging.getLogger(__name__)

try:  # the zstd decompression error of a damaged chunk
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover - mcap depends on zstandard
    class _ZstdError(Exception):
        pass

# What reading a damaged or truncated data section can raise.
_DAMAGE = (McapError, EOFError, struct.error, ValueError, _ZstdError)


class BagError(AlmegaFtoError):
    """A file is not an MCAP bag, or one of its messages cannot be decoded."""


class BagMessage(NamedTuple):
    """One decoded message of a bag.

    Attributes:
        topic: Topic name.
        log_time_ns: Receive time [ns].
        publish_time_ns: Publish time [ns] (``header.stamp`` for stamped types in our bags).
        msg: The decoded message (attributes named like the .msg fields).
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    msg: Any


@dataclass
class ReadStats:
    """What a read recovered.

    Attributes:
        profile: The MCAP header profile (``ros2`` for rosbag2 bags).
        messages: Messages yielded (after the topic filter).
        chunks: Complete chunks read.
        complete: True when the footer was reached (the file was closed properly).
        error: Why reading stopped early (empty when complete).
        statistics: The Statistics record of the summary, when the file has one.
        topics: ``{topic: message type}`` of every channel seen.
        metadata: ``{name: {key: value}}`` of every Metadata record seen.
        malformed: ``{topic: count}`` of the payloads that did not decode, which the samples'
            readers set aside (:func:`~.messages.iter_messages`).
    """

    profile: str = ''
    messages: int = 0
    chunks: int = 0
    complete: bool = False
    error: str = ''
    statistics: Optional[Statistics] = None
    topics: Dict[str, str] = field(default_factory=dict)
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)
    malformed: Dict[str, int] = field(default_factory=dict)


def _records(stream: '_FileRecords', stats: ReadStats, path: Path,
             skip: Container[int] = (),
             split: Optional[Callable[[Chunk, Container[int]], List[Any]]] = None
             ) -> Iterator[Any]:
    """Yield the records of the file, chunks broken up; stop quietly at damage past the header.

    Messages of the channels in ``skip`` (which the caller may fill while it reads) are left
    out of the chunks they are in. ``split`` breaks a chunk up instead of :func:`breakup`
    (the compiled bag read: :func:`framed_chunk`); what it raises counts as damage.

    Raises:
        BagError: The file does not start with the MCAP magic and a Header record.
    """
    iterator = iter(stream.records)
    try:
        first = next(iterator)
    except (InvalidMagic, StopIteration) + _DAMAGE as exc:
        raise BagError(f'{path} is not an MCAP bag ({type(exc).__name__}: {exc})') from None
    if not isinstance(first, Header):
        raise BagError(f'{path} is not an MCAP bag (first record {type(first).__name__})')
    stats.profile = first.profile
    while True:
        try:
            record = next(iterator)
            inner = (split or breakup)(record, skip) if isinstance(record, Chunk) else None
        except StopIteration:
            stats.complete = True
            return
        except _DAMAGE as exc:
            stats.error = f'{type(exc).__name__}: {exc}'.rstrip(': ')
            _LOG.warning('%s is truncated or damaged after %d complete chunks (%s); '
                         'read what precedes', path, stats.chunks, stats.error)
            return
        if inner is None:
            yield record
        else:
            stats.chunks += 1
            yield from inner


#: Record header (opcode, length) and a Message record's fixed fields (MCAP specification).
_RECORD = struct.Struct('<BQ')
_MESSAGE = struct.Struct('<HIQQ')
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05


def chunk_bytes(chunk: Chunk) -> bytes:
    """Return a chunk's records, decompressed (zstd, lz4 or none), its CRC checked.

    Raises:
        McapError: A CRC mismatch or an unsupported compression.
    """
    if chunk.compression == 'zstd':
        import zstandard
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == 'lz4':
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == '':
        data = chunk.data
    else:
        raise McapError(f'unsupported chunk compression {chunk.compression!r}')
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return data


def breakup(chunk: Chunk, skip: Container[int] = ()) -> List[Any]:
    """Return the Schema, Channel and Message records of a chunk (as mcap's
    ``breakup_chunk(chunk, validate_crc=True)``; other records, and the messages of the
    channels in ``skip``, are left out).

    The message records, nearly all of a bag, are read with one ``struct`` call each, not
    through mcap's byte stream: that stream's per-field reads were most of a bag's read time.

    Raises:
        McapError, EOFError: A damaged chunk (CRC, a record past its end).
    """
    data = chunk_bytes(chunk)
    records: List[Any] = []
    append = records.append
    header, fields = _RECORD.unpack_from, _MESSAGE.unpack_from
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = header(data, pos)
        body = pos + 9
        pos = body + length
        if pos > end or (opcode == _OP_MESSAGE and length < 22):
            raise EOFError('a record runs past the end of its chunk')
        if opcode == _OP_MESSAGE:
            channel_id, sequence, log_time, publish_time = fields(data, body)
            if channel_id in skip:
                continue
            append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                           publish_time=publish_time, data=data[body + 22:pos]))
        elif opcode in (_OP_SCHEMA, _OP_CHANNEL):
            append(_READ[opcode].read(ReadDataStream(BytesIO(data[body:pos]))))
    return records


class FramedChunk(NamedTuple):
    """A chunk's records, decompressed, for the compiled walk (:func:`framed_chunk`).

    Attributes:
        data: The records (bytes).
        others: Its Schema and Channel records, parsed, each with where its content starts
            and where it ends in ``data`` (byte offsets), in order.
    """

    data: bytes
    others: List[Tuple[Any, int, int]]


def framed_chunk(chunk: Chunk, framing: Callable[[bytes], Optional[list]]) -> List[Any]:
    """Return ``[FramedChunk]``: a chunk decompressed (:func:`chunk_bytes`) with its Schema and
    Channel records parsed, its framing checked by ``framing`` (the kernel's: None when a
    record runs past the chunk, else ``[(opcode, body, end)]`` of those records).

    Raises:
        McapError, EOFError: A damaged chunk: what :func:`breakup` raises on it.
    """
    data = chunk_bytes(chunk)
    found = framing(data)
    if found is None:
        breakup(chunk)      # raises the reference's error
        raise EOFError('a record runs past the end of its chunk')
    others = [(_READ[opcode].read(ReadDataStream(BytesIO(data[body:end]))), body, end)
              for opcode, body, end in found]
    return [FramedChunk(data, others)]


#: The MCAP magic that opens and closes a file.
_MAGIC = b'\x89MCAP0\r\n'
#: Top-level records read with mcap's record classes; the indexes, attachments and summary
#: offsets are skipped (the readers here go through the data section in order).
_READ = {0x01: Header, 0x02: Footer, 0x03: Schema, 0x04: Channel, 0x0B: Statistics,
         0x0C: Metadata, 0x0F: DataEnd}
_OP_CHUNK, _OP_FOOTER = 0x06, 0x02
_CHUNK = struct.Struct('<QQQI')     # message start and end time, uncompressed size and CRC


class _FileRecords:
    """The records of an MCAP file, in order, chunks whole (what ``_records`` iterates).

    A replacement of mcap's ``StreamReader(emit_chunks=True)`` that reads the file through a
    memory map and parses the record framing with ``struct``, skipping the index records
    (mcap's reader parses every MessageIndex entry, a fifth of a bag's read time).

    Raises (while iterating):
        InvalidMagic: The file does not start with the MCAP magic.
        EOFError: A record runs past the end of the file (a truncated file).
    """

    def __init__(self, file: Any) -> None:
        self._file = file

    @property
    def records(self) -> Iterator[Any]:
        """Yield the records (see the class docstring)."""
        try:
            data = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:          # an empty file cannot be mapped
            data = b''
        try:
            yield from self._walk(data)
        finally:
            if isinstance(data, mmap.mmap):
                data.close()

    @staticmethod
    def _walk(data) -> Iterator[Any]:
        if data[:8] != _MAGIC:
            raise InvalidMagic(bytes(data[:8]))
        header, size = _RECORD.unpack_from, len(data)
        pos = 8
        while True:
            if pos + 9 > size:
                raise EOFError('the file ends inside a record header')
            opcode, length = header(data, pos)
            body = pos + 9
            pos = body + length
            if pos > size:
                raise EOFError('a record runs past the end of the file')
            if opcode == _OP_CHUNK:
                start, end, uncompressed_size, crc = _CHUNK.unpack_from(data, body)
                at = body + 28
                (name_len,) = struct.unpack_from('<I', data, at)
                compression = bytes(data[at + 4:at + 4 + name_len]).decode()
                at += 4 + name_len
                (records_len,) = struct.unpack_from('<Q', data, at)
                yield Chunk(compression=compression, data=bytes(data[at + 8:at + 8 + records_len]),
                            message_start_time=start, message_end_time=end,
                            uncompressed_crc=crc, uncompressed_size=uncompressed_size)
            elif opcode == _OP_MESSAGE:
                channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, body)
                yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                              publish_time=publish_time, data=bytes(data[body + 22:pos]))
            elif opcode in _READ:
                record = _READ[opcode].read(ReadDataStream(BytesIO(data[body:pos])))
                if opcode == _OP_FOOTER and data[pos:pos + 8] != _MAGIC:
                    raise EOFError('the file ends before its closing magic')
                yield record
                if opcode == _OP_FOOTER:
                    return


def _stream(file: Any) -> _FileRecords:
    """Return the records of an open MCAP file, chunks whole (to count them)."""
    return _FileRecords(file)


def take_record(record: Any, channels: Dict[int, Channel], schemas: Dict[int, Schema],
                stats: ReadStats) -> None:
    """Note a record other than a message: a channel, schema, metadata or statistics."""
    if isinstance(record, Channel):
        channels[record.id] = record
        schema = schemas.get(record.schema_id)
        stats.topics[record.topic] = schema.name if schema is not None else ''
    elif isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Metadata):
        stats.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Statistics):
        stats.statistics = record


class BagReader:
    """Sequential reader of one MCAP bag with ``ros2msg``/``cdr`` channels.

    Args:
        path: The ``.mcap`` file.

    Raises:
        BagError: The path does not exist or is a directory.
    """

    path: Path
    stats: ReadStats

    def __init__(self, path: Union[str, os.PathLike]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise BagError(f'{self.path} is not a file')
        self.stats = ReadStats()

    def messages(self, topics: Optional[Iterable[str]] = None,
                 stats: Optional[ReadStats] = None) -> Iterator[BagMessage]:
        """Yield every message (of ``topics``, if given), decoded, in file order.

        A truncated file yields the messages of its complete chunks, then stops (a warning is
        logged; :attr:`stats` says how many messages and chunks were recovered).

        Args:
            topics: Topic names to keep; None for all.
            stats: Filled in as reading proceeds (also kept as :attr:`stats`); None for a new
                one.

        Yields:
            :class:`BagMessage` tuples ``(topic, log_time_ns, publish_time_ns, msg)``.

        Raises:
            BagError: Not an MCAP bag, or a wanted channel whose messages cannot be decoded
                (not ``cdr`` with a ``ros2msg`` schema, or a payload that does not match it).
        """
        wanted: Optional[Set[str]] = set(topics) if topics is not None else None
        if stats is None:
            stats = ReadStats()
        self.stats = stats
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, Channel] = {}
        decoders: Dict[int, Callable[[bytes], Any]] = {}
        # imported here: reading the records alone (messages.py, the metadata) does not need it
        from mcap_ros2.decoder import DecoderFactory
        factory = DecoderFactory()
        with open(self.path, 'rb') as stream:
            for record in _records(_stream(stream), stats,
                                   self.path):
                if isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise BagError(f'{self.path}: message on unknown channel '
                                       f'{record.channel_id}')
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    decoder = decoders.get(record.channel_id)
                    if decoder is None:
                        decoder = self._decoder(factory, channel, schemas)
                        decoders[record.channel_id] = decoder
                    try:
                        msg = decoder(record.data)
                    except Exception as exc:  # the decoder raises assorted errors
                        raise BagError(f'{self.path}: cannot decode a message on '
                                       f'{channel.topic} ({type(exc).__name__}: {exc})') from None
                    stats.messages += 1
                    yield BagMessage(channel.topic, record.log_time, record.publish_time, msg)
                else:
                    take_record(record, channels, schemas, stats)

    def _decoder(self, factory: Any, channel: Channel,
                 schemas: Dict[int, Schema]) -> Callable[[bytes], Any]:
        schema = schemas.get(channel.schema_id)
        try:
            decoder = factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:
            raise BagError(f'{self.path}: schema of {channel.topic} cannot be parsed '
                           f'({type(exc).__name__}: {exc})') from None
        if decoder is None:
            encoding = schema.encoding if schema is not None else 'none'
            raise BagError(f'{self.path}: topic {channel.topic} has message encoding '
                           f'{channel.message_encoding!r} and schema encoding {encoding!r}; '
                           "only 'cdr' with 'ros2msg' can be decoded (pass topics= to skip it)")
        return decoder

    def scan(self) -> ReadStats:
        """Read the whole file without decoding messages; return what it holds.

        Returns:
            The stats (topics, metadata, statistics, chunks; ``messages`` counts all messages).

        Raises:
            BagError: Not an MCAP bag.
        """
        self.stats = stats = ReadStats()
        schemas: Dict[int, Schema] = {}
        with open(self.path, 'rb') as stream:
            for record in _records(_stream(stream), stats,
                                   self.path):
                if isinstance(record, Message):
                    stats.messages += 1
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    stats.topics[record.topic] = schema.name if schema is not None else ''
                elif isinstance(record, Metadata):
                    stats.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Statistics):
                    stats.statistics = record
        return stats


def read_bag(path: Union[str, os.PathLike], topics: Optional[Iterable[str]] = None,
             stats: Optional[ReadStats] = None) -> Iterator[BagMessage]:
    """Yield the decoded messages of an MCAP bag (ours or rosbag2's), in file order.

    Robust to a truncated file: yields every message of every complete chunk, then logs a
    warning naming how many chunks were recovered.

    Args:
        path: The ``.mcap`` file.
        topics: Topic names to keep; None for all.
        stats: If given, filled in as reading proceeds (messages, chunks, complete, error,
            topics, metadata, statistics).

    Yields:
        :class:`BagMessage` tuples ``(topic, log_time_ns, publish_time_ns, msg)``.

    Raises:
        BagError: The file is not an MCAP bag, or a wanted message cannot be decoded.
    """
    return BagReader(path).messages(topics, stats)


def read_metadata(path: Union[str, os.PathLike]) -> Dict[str, Dict[str, str]]:
    """Return ``{name: {key: value}}`` of every Metadata record of a bag (truncated or not).

    Raises:
        BagError: The file is not an MCAP bag.
    """
    return BagReader(path).scan().metadata


def count_messages(path: Union[str, os.PathLike]) -> Dict[str, int]:
    """Return ``{topic: number of messages}`` by reading the whole bag (no decoding).

    Raises:
        BagError: The file is not an MCAP bag.
    """
    counts: Dict[str, int] = {}
    channels: Dict[int, str] = {}
    stats = ReadStats()
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path} is not a file')
    with open(path, 'rb') as stream:
        for record in _records(_stream(stream), stats, path):
            if isinstance(record, Channel):
                channels[record.id] = record.topic
                counts.setdefault(record.topic, 0)
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id, f'<channel {record.channel_id}>')
                counts[topic] = counts.get(topic, 0) + 1
    return counts


__all__: List[str] = ['BagError', 'BagMessage', 'BagReader', 'FramedChunk', 'ReadStats',
                      'count_messages', 'framed_chunk', 'read_bag', 'read_metadata',
                      'take_record']
