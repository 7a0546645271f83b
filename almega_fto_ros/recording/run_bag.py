"""Write an offline closed-loop run as the MCAP bag the ROS system would have recorded.

:func:`write_run_bag` turns a :class:`~almega_fto_ros.core.closed_loop.RunResult` into a
rosbag2-convention bag (:class:`~.writer.BagWriter`) with the topics and types that
``bringup --record`` records for the same run, so that ``report`` (and every reader of
:mod:`.samples`) reads an offline run exactly as a recorded one:

============================================  ==============================  ================
topic                                         type                            content
============================================  ==============================  ================
``/joint_states``                             sensor_msgs/msg/JointState      q, v, effort
``/almega_sim/true_disturbance``              sensor_msgs/msg/JointState      effort = tau_d
``/fto_observer/external_joint_torques``      sensor_msgs/msg/JointState      effort = tau_hat
``/fto_observer/collision``                   std_msgs/msg/Bool               the latched flag
``/effort_controller/commands``               std_msgs/msg/Float64MultiArray  tau_cmd
============================================  ==============================  ================

Per sample k, what is written and when:

- header stamps: ``stamp[k]`` [s] rounded to ns (the logger's stamp; ``RunResult.stamp`` when
  the run has one, else the sample time ``t[k]``);
- log times [ns]: ``round(t[k] * 1e9)`` plus 0, 1, 2, 3, 4 ns for the topics in the order the
  ROS system publishes them (state, truth, estimate, collision flag, command), so they
  increase strictly (for any rate below 200 MHz) and every message of sample k is logged
  before any of sample k + 1: a reader's zero-order hold of the commands gives state k + 1
  the command computed at k, the torque applied up to it;
- ``/joint_states`` carries q [rad], v [rad/s] and the torque sensor's reading [N·m]
  (``RunResult.effort``, else ``tau``);
- samples dropped from the logged stream (``RunResult.received[k]`` False) are left out of the
  state, truth, estimate and collision topics (the observer consumes the logged stream); the
  commands are written for every sample (the plant received each of them).

CDR: every payload is little-endian plain CDR (``CDR_LE``), encoded here (no rclpy), the bytes
rosbags' serializer produces (``test_samples`` checks it); ``rclpy.serialization`` would add
uninitialised trailing padding.

The bag's ``almega_fto_ros`` Metadata record has the keys of ``bringup --record``'s
(:data:`.run_config.METADATA_KEYS`); given the scenario's parameters, ``params_yaml`` holds
them as bringup writes them (``{node: {'ros__parameters': ...}}``,
:func:`.run_config.params_yaml`), with the observer set to the run's primary observer, so that
``report`` rebuilds the same reference, events and table labels and prints the numbers
``simulate`` prints.
"""

import os
from pathlib import Path
import struct
from typing import Any, Dict, Mapping, Optional, Sequence, Union

import numpy as np

from .. import __version__
from ..errors import ParameterError
from .samples import COLLISION, COMMANDS, ESTIMATES, NS, STATES, TRUTH
from .run_config import params_yaml as encode_params
from .writer import BagWriter, METADATA_NAME

#: The topics written, with their types, in the order one sample's messages are logged.
RUN_TOPICS = (
    (STATES, 'sensor_msgs/msg/JointState'),
    (TRUTH, 'sensor_msgs/msg/JointState'),
    (ESTIMATES, 'sensor_msgs/msg/JointState'),
    (COLLISION, 'std_msgs/msg/Bool'),
    (COMMANDS, 'std_msgs/msg/Float64MultiArray'),
)
#: The ``mode`` the record names for an offline run.
OFFLINE_MODE = 'offline'
#: The node names of ``params_yaml`` (``core.params.NODES``) and the observer's one.
_SIM, _OBSERVER = 'almega_sim', 'fto_observer'

_CDR_LE = b'\x00\x01\x00\x00'
_EMPTY = np.zeros(0, dtype='<f8')
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


class _Cdr:
    """A little-endian plain-CDR payload under construction (alignment from the payload start)."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, size: int) -> None:
        """Pad to a multiple of ``size`` bytes from the payload start."""
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, value: int) -> None:
        """Append a uint32."""
        self.align(4)
        self.buf += _U32.pack(value)

    def stamp(self, ns: int) -> None:
        """Append a ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec) from ns."""
        self.align(4)
        sec, nanosec = divmod(int(ns), NS)
        self.buf += _STAMP.pack(sec, nanosec)

    def string(self, text: str) -> None:
        """Append a string (uint32 length with the NUL, the bytes, the NUL)."""
        data = text.encode('utf-8') + b'\x00'
        self.u32(len(data))
        self.buf += data

    def strings(self, texts: Sequence[str]) -> None:
        """Append a ``string[]``."""
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def boolean(self, value: bool) -> None:
        """Append a bool (one byte)."""
        self.buf += b'\x01' if value else b'\x00'

    def bytes(self) -> bytes:
        """Return the payload."""
        return bytes(self.buf)


class _JointStateLayout:
    """The constant bytes of the JointStates of one name list and array sizes.

    With the names and the array lengths fixed, every offset of the payload is fixed: a
    message is the encapsulation header, its stamp, the constant frame_id and names, and per
    array a constant count (with its padding) followed by the values.

    Args:
        names: ``name``.
        sizes: The lengths of position, velocity and effort.
        frame_id: ``header.frame_id``.
    """

    def __init__(self, names: Sequence[str], sizes: Sequence[int], frame_id: str) -> None:
        cdr = _Cdr()
        cdr.stamp(0)
        cdr.string(frame_id)
        cdr.strings(list(names))
        self.head = bytes(cdr.buf[12:])  # after the encapsulation header and the stamp
        self.segments = []
        for size in sizes:
            start = len(cdr.buf)
            cdr.u32(size)
            if size:
                cdr.align(8)
            self.segments.append(bytes(cdr.buf[start:]))
            cdr.buf += b'\x00' * (8 * size)

    def encode(self, stamp_ns: int, arrays: Sequence[np.ndarray]) -> bytes:
        """Return the payload of one message (``arrays``: little-endian float64 rows)."""
        parts = [_CDR_LE, _STAMP.pack(*divmod(int(stamp_ns), NS)), self.head]
        for segment, values in zip(self.segments, arrays):
            parts.append(segment)
            parts.append(values.tobytes())
        return b''.join(parts)


_LAYOUTS: Dict[tuple, _JointStateLayout] = {}


def _layout(names: Sequence[str], sizes: Sequence[int], frame_id: str = '') -> _JointStateLayout:
    """Return the (cached) layout of the JointStates of ``names`` and array ``sizes``."""
    key = (tuple(names), tuple(sizes), frame_id)
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _JointStateLayout(names, sizes, frame_id)
        if len(_LAYOUTS) < 64:
            _LAYOUTS[key] = layout
    return layout


def _f8(values: Any) -> np.ndarray:
    """Return ``values`` as a contiguous little-endian float64 array."""
    return np.ascontiguousarray(values, dtype='<f8')


def joint_state_cdr(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                    velocity: Sequence[float] = (), effort: Sequence[float] = (),
                    frame_id: str = '') -> bytes:
    """Return the CDR payload of a ``sensor_msgs/msg/JointState``.

    Args:
        stamp_ns: ``header.stamp`` [ns].
        names: ``name``.
        position: ``position`` [rad] (may be empty).
        velocity: ``velocity`` [rad/s] (may be empty).
        effort: ``effort`` [N·m] (may be empty).
        frame_id: ``header.frame_id``.

    Returns:
        The serialized message, with its 4-byte encapsulation header.
    """
    arrays = [_f8(a).ravel() for a in (position, velocity, effort)]
    return _layout(names, [a.size for a in arrays], frame_id).encode(stamp_ns, arrays)


def _float64_multi_array_prefix(size: int, label: str) -> bytes:
    """Return the payload of a Float64MultiArray of ``size`` values, up to the values."""
    cdr = _Cdr()
    if label:
        cdr.u32(1)
        cdr.string(label)
        cdr.u32(size)
        cdr.u32(size)
    else:
        cdr.u32(0)
    cdr.u32(0)  # data_offset
    cdr.u32(size)
    if size:
        cdr.align(8)
    return cdr.bytes()


def float64_multi_array_cdr(data: Sequence[float], label: str = 'joints') -> bytes:
    """Return the CDR payload of a ``std_msgs/msg/Float64MultiArray``.

    The layout is the one the controller node publishes: one dimension ``label`` of size and
    stride ``len(data)``, ``data_offset`` 0 (no dimension when ``label`` is empty).

    Args:
        data: ``data`` (e.g. the joint torques [N·m]).
        label: The dimension's label; '' for an empty layout (ros2_control's commands).

    Returns:
        The serialized message.
    """
    values = _f8(data).ravel()
    return _float64_multi_array_prefix(values.size, label) + values.tobytes()


def bool_cdr(value: bool) -> bytes:
    """Return the CDR payload of a ``std_msgs/msg/Bool``."""
    cdr = _Cdr()
    cdr.boolean(bool(value))
    return cdr.bytes()


def _series(result: Any, name: str, fallback: str) -> np.ndarray:
    """Return ``result.<name>``, or ``result.<fallback>`` when the run has no such series."""
    value = getattr(result, name, None)
    return np.asarray(getattr(result, fallback) if value is None else value)


def _check_rows(name: str, array: np.ndarray, rows: int, cols: Optional[int]) -> np.ndarray:
    shape = (rows,) if cols is None else (rows, cols)
    if array.shape != shape:
        raise ParameterError(f'RunResult.{name}', f'shape {array.shape}', f'shape {shape}')
    return array


def _scenario_parts(values: Any) -> tuple:
    """Return ``(name, files, {node: params})`` of a Scenario, a params dict or None."""
    if values is None:
        return '', [], None
    if isinstance(values, Mapping):
        return '', [], dict(values)
    nodes = getattr(values, 'values', None)
    if isinstance(nodes, Mapping):  # a core.scenario.Scenario
        return str(getattr(values, 'name', '')), list(getattr(values, 'files', [])), dict(nodes)
    raise ParameterError('values', type(values).__name__,
                         "the scenario's {node: parameters} dict, a Scenario or None")


def run_metadata(result: Any, values: Any = None) -> Dict[str, str]:
    """Return the ``almega_fto_ros`` Metadata record of an offline run's bag.

    Args:
        result: The run (``joint_names``, ``t``, ``primary``).
        values: The scenario's ``{node: completed parameters}`` (``Scenario.values``), or the
            :class:`~almega_fto_ros.core.scenario.Scenario` itself (which also gives the
            scenario's name and files); None: ``params_yaml`` is empty, and ``report`` uses its
            defaults.

    Returns:
        ``{key: value}`` with the keys of :data:`.run_config.METADATA_KEYS`.

    Raises:
        ParameterError: ``values`` is none of those.
    """
    name, files, nodes = _scenario_parts(values)
    t = np.asarray(result.t, dtype=float)
    primary = str(getattr(result, 'primary', '') or '')
    if nodes is not None:
        tree = {node: {'ros__parameters': dict(params)} for node, params in nodes.items()}
        if primary and _OBSERVER in tree:
            tree[_OBSERVER]['ros__parameters']['observer'] = primary
        params_yaml = encode_params(tree)
        rate = float(nodes.get(_SIM, {}).get('rate_hz', 0.0) or 0.0)
        observer = primary or str(nodes.get(_OBSERVER, {}).get('observer', ''))
    else:
        params_yaml = ''
        rate = 0.0
        observer = primary
    if not rate and t.size > 1:
        rate = 1.0 / float(np.median(np.diff(t)))
    return {
        'scenario': name,
        'scenario_file': str(files[-1]) if files else '',
        'system_params_file': str(files[0]) if len(files) > 1 else '',
        'mode': OFFLINE_MODE,
        'rate_hz': repr(rate),
        'duration': repr(float(t[-1] - t[0]) if t.size else 0.0),
        'observer': observer,
        'params_yaml': params_yaml,
        'created_by': f'write_run_bag (almega_fto_ros {__version__})',
    }


def write_run_bag(result: Any, path: Union[str, os.PathLike],
                  values: Optional[Mapping[str, dict]] = None,
                  overwrite: bool = False) -> Path:
    """Write an offline closed-loop run as a rosbag2-style MCAP bag (see the module docstring).

    Optional series of the run, used when present (``getattr``), else their fallback:
    ``effort`` (N, n) [N·m], the torque sensor's reading (fallback ``tau``); ``stamp`` (N,)
    [s], the logger's stamps, which may jitter (fallback ``t``); ``received`` (N,) bool, False
    for a sample dropped from the logged stream (fallback: all True).

    Args:
        result: A :class:`~almega_fto_ros.core.closed_loop.RunResult` (N samples, n joints).
        path: The ``.mcap`` file to create.
        values: The scenario's ``{node: completed parameters}`` (``Scenario.values``; a
            ``Scenario`` is accepted too), stored as ``params_yaml``; None for none.
        overwrite: Replace an existing file.

    Returns:
        The path written.

    Raises:
        ParameterError: A series has the wrong shape, the run has no samples, ``values`` is
            not parameters, or the path exists (without ``overwrite``) or cannot be created.
    """
    names = [str(j) for j in result.joint_names]
    n = len(names)
    t = np.asarray(result.t, dtype=float)
    rows = t.size
    if rows == 0 or t.ndim != 1:
        raise ParameterError('RunResult.t', f'shape {t.shape}', 'at least one sample time')
    q = _check_rows('q', np.asarray(result.q, dtype=float), rows, n)
    v = _check_rows('v', np.asarray(result.v, dtype=float), rows, n)
    effort = _check_rows('effort', _series(result, 'effort', 'tau').astype(float), rows, n)
    stamps = _check_rows('stamp', _series(result, 'stamp', 't').astype(float), rows, None)
    received = getattr(result, 'received', None)
    received = (np.ones(rows, dtype=bool) if received is None
                else _check_rows('received', np.asarray(received, dtype=bool), rows, None))
    tau_d = _check_rows('tau_d', np.asarray(result.tau_d, dtype=float), rows, n)
    tau_cmd = _check_rows('tau_cmd', np.asarray(result.tau_cmd, dtype=float), rows, n)
    primary = getattr(result, 'primary', '') or next(iter(result.tau_hat), '')
    tau_hat = (_check_rows(f'tau_hat[{primary}]', np.asarray(result.tau_hat[primary], float),
                           rows, n) if primary in (result.tau_hat or {}) else None)
    collision = getattr(result, 'collision', None)
    if collision is not None:
        collision = _check_rows('collision', np.asarray(collision, dtype=bool), rows, None)
    metadata = run_metadata(result, values)
    stamp_ns = np.rint(stamps * NS).astype(np.int64)
    log_ns = np.rint(t * NS).astype(np.int64)
    path = Path(path)
    state_layout = _layout(names, (n, n, n))
    torque_layout = _layout(names, (0, 0, n))
    command_prefix = _float64_multi_array_prefix(n, 'joints')
    q, v, effort, tau_d, tau_cmd = (_f8(a) for a in (q, v, effort, tau_d, tau_cmd))
    if tau_hat is not None:
        tau_hat = _f8(tau_hat)
    flags = (bool_cdr(False), bool_cdr(True))
    with BagWriter(path, overwrite=overwrite, metadata=metadata,
                   clock=lambda: 0.0) as writer:  # chunks cut by size only: reproducible
        for topic, type_name in RUN_TOPICS:
            if (topic == ESTIMATES and tau_hat is None
                    or topic == COLLISION and collision is None):
                continue
            writer.add_topic(topic, type_name)
        state_ch, truth_ch, estimate_ch, flag_ch, command_ch = [writer.channel_id(topic)
                                                                for topic, _ in RUN_TOPICS]
        write = writer.write_channel
        for k in range(rows):
            log = int(log_ns[k])
            if received[k]:
                stamp = int(stamp_ns[k])
                write(state_ch, state_layout.encode(stamp, (q[k], v[k], effort[k])), log)
                write(truth_ch, torque_layout.encode(stamp, (_EMPTY, _EMPTY, tau_d[k])),
                      log + 1)
                if tau_hat is not None:
                    write(estimate_ch,
                          torque_layout.encode(stamp, (_EMPTY, _EMPTY, tau_hat[k])), log + 2)
                if collision is not None:
                    write(flag_ch, flags[bool(collision[k])], log + 3)
            write(command_ch, command_prefix + tau_cmd[k].tobytes(), log + 4)
    return path


__all__ = ['METADATA_NAME', 'RUN_TOPICS', 'bool_cdr', 'float64_multi_array_cdr',
           'joint_state_cdr', 'run_metadata', 'write_run_bag']
