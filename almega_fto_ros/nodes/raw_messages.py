"""Publishing pre-serialized CDR bytes: :class:`RawStamped`, a template message whose stamp
and float64 blocks are written in place."""

import struct
from typing import Callable

from .conversions import CDR_STAMP as _STAMP


class RawStamped:
    """Pre-serialized message whose last ``n`` float64 values and header stamp change.

    Publishing CDR bytes skips rclpy's conversion of the Python message (its fields one by
    one) and the serialization: the bytes of a template message are copied and the stamp
    (bytes 4-12, after the encapsulation header, for a message that begins with a
    std_msgs/Header) and blocks of ``n`` consecutive doubles are written in place. Where each
    block is is found by serializing the template with marker values; the last block must end
    the message. For JointState (names fixed; position, velocity, effort), Float64MultiArray
    (layout fixed, the data; no stamp) and WrenchStamped (the six wrench components).

    Args:
        make: Returns the message with the fixed fields set and ``blocks`` lists of values.
        n: The number of float64 values of each block.
        stamped: Whether the message begins with a header.
        blocks: How many blocks of ``n`` values.
    """

    def __init__(self, make: Callable[..., object], n: int, stamped: bool = True,
                 blocks: int = 1) -> None:
        from rclpy.serialization import serialize_message
        self._values = struct.Struct(f'<{n}d')
        markers = [[(b * n + k + 1) * 1.2345678901234567e-300 for k in range(n)]
                   for b in range(blocks)]
        self._buf = bytearray(serialize_message(make(*markers)))
        if self._buf[:2] != b'\x00\x01':
            raise RuntimeError('expected little-endian plain CDR')  # every x86/ARM host
        self._at = [bytes(self._buf).find(self._values.pack(*m)) for m in markers]
        if min(self._at) < 0:
            raise RuntimeError('the values are not consecutive doubles of the message')
        # rclpy's serialize_message returns its buffer with trailing bytes past the message
        # (uninitialized); the last block ends the message of every type used here
        del self._buf[max(self._at) + 8 * n:]
        self._stamped = stamped

    def __call__(self, *values, ns: int = 0) -> bytes:
        """Return the bytes with the blocks ``values`` (lists of n floats) and the stamp
        ``ns`` [ns]."""
        buf = self._buf
        if self._stamped:
            _STAMP.pack_into(buf, 4, *divmod(ns, 1_000_000_000))
        for at, block in zip(self._at, values):
            self._values.pack_into(buf, at, *block)
        return bytes(buf)


def raw_wrench(frame: str) -> RawStamped:
    """Return the :class:`RawStamped` of a ``geometry_msgs/WrenchStamped`` in ``frame``: one
    block of six values, force then torque [N, N·m]."""
    from geometry_msgs.msg import Vector3, Wrench, WrenchStamped
    from std_msgs.msg import Header
    return RawStamped(lambda x: WrenchStamped(
        header=Header(frame_id=frame),
        wrench=Wrench(force=Vector3(x=x[0], y=x[1], z=x[2]),
                      torque=Vector3(x=x[3], y=x[4], z=x[5]))), 6)
