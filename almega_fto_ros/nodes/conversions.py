"""Message <-> array conversion by joint name, with validation (no rclpy import).

Consumers map ``JointState`` by ``name``, never by order (docs/ROS.md, "Topics"). Joints the model
does not actuate (a gripper's, a linear axis's) are ignored, as a driver's joint_states carry them.
A message with missing or duplicated names, arrays of the wrong length or non-finite values
(in the joints used) is rejected with a :class:`MessageError` whose text says why; the caller
counts and logs it.
"""

import struct
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from ..recording.cdr import decode_float64_multi_array, is_plain_cdr, JointStateDecoder

from ..errors import MessageError

NS = 1_000_000_000
#: Topics that stay global when a system runs in a namespace (docs/ROS.md, "Your own arm"): a
#: namespaced recorder records them too. Not ``/clock``: two lockstep systems on one graph would
#: fight over one simulation time, so ``bringup --namespace NS`` gives each its own ``NS/clock``.
GLOBAL_TOPICS = ('/diagnostics', '/rosout', '/tf', '/tf_static')
#: The reject reason of a payload that does not decode (:class:`MessageError` ``kind``).
MALFORMED = 'malformed CDR payload'


def in_namespace(topic: str, namespace: str = '') -> str:
    """Return the name that ``topic`` (as seen in the root namespace) has in ``namespace``.

    ``/joint_states`` in ``/left_arm`` is ``/left_arm/joint_states``, ``/clock`` is
    ``/left_arm/clock`` (bringup remaps it); the names of :data:`GLOBAL_TOPICS` stay.
    """
    if not namespace or namespace == '/' or topic in GLOBAL_TOPICS:
        return topic
    return namespace.rstrip('/') + topic


def stamp_to_ns(stamp) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def ns_to_stamp(ns: int, stamp) -> None:
    """Write integer nanoseconds into a ``builtin_interfaces/Time`` in place."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS)


def seconds_to_ns(t: float) -> int:
    """Return a time in seconds as integer nanoseconds (rounded)."""
    return int(round(t * NS))


class JointStateMapper:
    """Map ``sensor_msgs/JointState`` fields to arrays in a fixed joint order.

    Args:
        joint_names: The order the arrays use (the model's actuated joints).
    """

    def __init__(self, joint_names: Sequence[str]) -> None:
        self.joint_names = list(joint_names)
        self._known = set(self.joint_names)
        self._cache: Dict[Tuple[str, ...], object] = {}
        self._decode = JointStateDecoder()

    def index(self, names: Sequence[str]):
        """Return the positions of the model's joints in ``names`` (an index array, or None
        when ``names`` is exactly the model's order), cached per name list.

        Raises:
            MessageError: On duplicated names or a missing joint.
        """
        key = tuple(names)
        if key in self._cache:
            return self._cache[key]
        if len(set(key)) != len(key):
            dup = sorted({n for n in key if key.count(n) > 1})
            raise MessageError(f'duplicated joint names {dup}', 'duplicated joint names')
        missing = [n for n in self.joint_names if n not in key]
        if missing:
            raise MessageError(f'missing joints {missing} (got {list(key)})', 'missing joints')
        idx = [key.index(n) for n in self.joint_names]
        idx = None if idx == list(range(len(key))) else np.array(idx, dtype=np.intp)
        if len(self._cache) < 16:
            self._cache[key] = idx
        return idx

    def field(self, msg, name: str, idx, required: bool) -> Optional[np.ndarray]:
        """Return one field (position/velocity/effort) reordered, or None if empty.

        Raises:
            MessageError: If the field has the wrong length, is non-finite, or is empty while
                required.
        """
        values = getattr(msg, name)
        if len(values) == 0:
            if required:
                raise MessageError(f'empty {name}')
            return None
        if len(values) != len(msg.name):
            raise MessageError(f'{name} has {len(values)} values for {len(msg.name)} names',
                               f'wrong {name} length')
        arr = (np.array(values, dtype=float) if idx is None
               else np.asarray(values, dtype=float)[idx])
        if not np.isfinite(arr).all():
            raise MessageError(f'non-finite {name}')
        return arr

    def convert(self, msg, need_effort: bool = False, need_velocity: bool = True):
        """Return (stamp [ns], q [rad], v [rad/s] or None, effort [N·m] or None).

        ``msg``: a ``sensor_msgs/JointState`` or a decoded
        :class:`~almega_fto_ros.recording.cdr.JointStateMsg` (``stamp_ns``, numpy arrays).

        Raises:
            MessageError: On any invalid content.
        """
        idx = self.index(msg.name)
        q = self.field(msg, 'position', idx, True)
        v = self.field(msg, 'velocity', idx, need_velocity)
        effort = self.field(msg, 'effort', idx, need_effort)
        ns = msg.stamp_ns if hasattr(msg, 'stamp_ns') else stamp_to_ns(msg.header.stamp)
        return ns, q, v, effort

    def convert_cdr(self, data: bytes, need_effort: bool = False, need_velocity: bool = True):
        """:meth:`convert` of a raw subscription's CDR bytes (decoded straight into arrays,
        no Python message object).

        Raises:
            MessageError: On a malformed payload or any invalid content.
        """
        return self.convert(self.decode(data), need_effort, need_velocity)

    def decode(self, data: bytes):
        """Return a raw subscription's JointState CDR bytes decoded
        (:class:`~almega_fto_ros.recording.cdr.JointStateMsg`: ``stamp_ns``, ``name``, arrays).

        Raises:
            MessageError: On a malformed payload.
        """
        try:
            return self._decode(data)
        except (ValueError, struct.error, IndexError, KeyError) as exc:
            raise MessageError(f'malformed CDR payload ({exc})', MALFORMED) from None


#: A std_msgs/Header stamp in little-endian CDR (sec int32, nanosec uint32), after the 4-byte
#: encapsulation header.
CDR_STAMP = struct.Struct('<iI')


def cdr_stamp_ns(data: bytes) -> int:
    """Return the header stamp [ns] of a stamped message's CDR bytes (one that begins with a
    std_msgs/Header), without decoding the rest.

    Raises:
        MessageError: On a payload too short to hold a stamp.
    """
    try:
        sec, nanosec = CDR_STAMP.unpack_from(data, 4)
    except struct.error as exc:
        raise MessageError(f'malformed CDR payload ({exc})', MALFORMED) from None
    return sec * 1_000_000_000 + nanosec


def check_command_cdr(data: bytes, n: int) -> np.ndarray:
    """:func:`check_command` of a raw subscription's CDR bytes (``std_msgs/Float64MultiArray``,
    decoded here: a typed subscription drops a payload it cannot deserialize before the node
    sees it, uncounted).

    Raises:
        MessageError: On a malformed payload or an invalid command.
    """
    if not is_plain_cdr(data):
        raise MessageError(f'malformed CDR payload ({len(data)} bytes, not plain CDR)',
                           MALFORMED)
    try:
        values = decode_float64_multi_array(data)
    except (ValueError, struct.error, IndexError, KeyError) as exc:
        raise MessageError(f'malformed CDR payload ({exc})', MALFORMED) from None
    return check_command(values, n)


def check_command(data: Sequence[float], n: int) -> np.ndarray:
    """Validate a Float64MultiArray effort command of ``n`` joints; return it as an array.

    Raises:
        MessageError: On a wrong length or a non-finite value.
    """
    if len(data) != n:
        raise MessageError(f'command has {len(data)} values, expected {n}', 'wrong command length')
    arr = np.array(data, dtype=float)  # a copy: a raw payload's array is a read-only view
    if not np.all(np.isfinite(arr)):
        raise MessageError('non-finite command value')
    return arr
