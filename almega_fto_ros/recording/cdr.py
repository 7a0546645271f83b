"""Fast CDR decoders: JointState, Float64MultiArray and Bool payloads.

The CDR payloads of ``sensor_msgs/JointState``, ``std_msgs/Float64MultiArray`` and
``std_msgs/Bool`` (plain CDR, either byte order) are decoded here, straight into numpy arrays,
with nothing but :mod:`struct` and numpy: the nodes take their JointState input with
:class:`JointStateDecoder` without loading the bag reader. The bag readers decode a channel
with these where they can (:class:`~.messages._ChannelDecoder` picks the path per channel),
else with mcap-ros2-support's decoder, as :func:`~.reader.read_bag` does.
"""

import struct
from typing import Dict, NamedTuple, Tuple

import numpy as np

#: Nanoseconds per second.
NS = 1_000_000_000

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
BOOL = 'std_msgs/msg/Bool'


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


class _Layout(NamedTuple):
    """Where the fields of JointState payloads of one length and frame_id length lie, when
    their names are ``names_bytes`` (the names region) and their array sizes ``counts``."""

    names_end: int
    names_bytes: bytes
    names: Tuple[str, ...]
    count_at: Tuple[int, int, int]
    counts: Tuple[int, int, int]
    array_at: Tuple[int, int, int]


class JointStateDecoder:
    """Decodes plain-CDR JointState payloads; caches the name lists (they rarely change).

    Used by the bag readers and by ``fto_observer``'s raw state subscription (no Python
    message object, the arrays straight from the bytes). The payloads of one stream nearly
    always share their layout (same frame, names and array sizes): the offsets found for the
    first one are kept, and a later payload of the same length and frame_id length whose names
    region and array sizes match is read at those offsets directly.
    """

    def __init__(self) -> None:
        self._names: Dict[bytes, Tuple[str, ...]] = {}
        self._layouts: Dict[Tuple[int, int, bool], _Layout] = {}

    def __call__(self, data: bytes) -> JointStateMsg:
        """Return the message; raise ValueError or struct.error on a malformed payload."""
        big = _PLAIN_CDR[data[1]]
        u32, stamp, f8 = _BE if big else _LE
        unpack = u32.unpack_from
        sec, nanosec = stamp.unpack_from(data, 4)
        frame_len = unpack(data, 12)[0]
        layout = self._layouts.get((len(data), frame_len, big))
        if layout is not None:
            start = (16 + frame_len + 3) & ~3
            c0, c1, c2 = layout.count_at
            if (data[start:layout.names_end] == layout.names_bytes
                    and (unpack(data, c0)[0], unpack(data, c1)[0], unpack(data, c2)[0])
                    == layout.counts):
                a0, a1, a2 = layout.array_at
                n0, n1, n2 = layout.counts
                return JointStateMsg(sec * NS + nanosec, layout.names,
                                     np.frombuffer(data, f8, n0, a0) if n0 else _EMPTY,
                                     np.frombuffer(data, f8, n1, a1) if n1 else _EMPTY,
                                     np.frombuffer(data, f8, n2, a2) if n2 else _EMPTY)
        return self._decode(data, u32, stamp, f8, sec, nanosec, frame_len, big)

    def _decode(self, data: bytes, u32, stamp, f8, sec: int, nanosec: int, frame_len: int,
                big: bool) -> JointStateMsg:
        """Decode field by field (and remember the layout, see the class docstring)."""
        unpack = u32.unpack_from
        # Offsets are from the start of the buffer; CDR aligns from byte 4 (after the
        # encapsulation header): to 4 bytes, (pos + 3) & ~3; to 8, ((pos + 3) & ~7) + 4.
        start = pos = (16 + frame_len + 3) & ~3  # after header.frame_id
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
        names_end = pos
        arrays, count_at, counts, array_at = [], [], [], []
        for _ in range(3):  # position, velocity, effort
            pos = (pos + 3) & ~3
            count = unpack(data, pos)[0]
            count_at.append(pos)
            counts.append(count)
            pos += 4
            if count:
                pos = ((pos + 3) & ~7) + 4
                end = pos + 8 * count
                if end > size:
                    raise ValueError('array past the end of the payload')
                arrays.append(np.frombuffer(data, f8, count, pos))
                array_at.append(pos)
                pos = end
            else:
                arrays.append(_EMPTY)
                array_at.append(pos)
        if len(self._layouts) < _NAMES_CACHE_SIZE:
            self._layouts[(size, frame_len, big)] = _Layout(
                names_end, bytes(key), names, tuple(count_at), tuple(counts), tuple(array_at))
        return JointStateMsg(sec * NS + nanosec, names, arrays[0], arrays[1], arrays[2])


def decode_float64_multi_array(data: bytes) -> np.ndarray:
    """Return the ``data`` of a plain-CDR ``std_msgs/Float64MultiArray`` payload."""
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


def decode_bool(data: bytes) -> bool:
    """Return the ``data`` of a plain-CDR ``std_msgs/Bool`` payload."""
    if len(data) < 5:
        raise ValueError('payload too short')
    return data[4] != 0


def is_plain_cdr(data: bytes) -> bool:
    """Return whether ``data`` begins with a plain-CDR encapsulation header (either byte
    order), the one encoding the decoders here read."""
    return len(data) >= 4 and data[0] == 0 and data[1] in _PLAIN_CDR


__all__ = ['BOOL', 'FLOAT64_MULTI_ARRAY', 'JOINT_STATE', 'JointStateDecoder', 'JointStateMsg',
           'NS', 'decode_bool', 'decode_float64_multi_array', 'is_plain_cdr']
