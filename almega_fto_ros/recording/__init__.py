"""rosbag2-convention MCAP recording: schemas, the bag writer and the bag reader (no rclpy).

- :mod:`.schema`: the ``ros2msg`` schema text of a message type, from the installed .msg files;
- :mod:`.writer`: :class:`BagWriter`, an MCAP writer with rosbag2's layout (profile ``ros2``,
  ``cdr`` channels with ``offered_qos_profiles``, zstd chunks, indexes, statistics);
- :mod:`.reader`: :func:`read_bag`, a decoding reader for ours and rosbag2's bags that recovers
  what a truncated (killed) recording holds;
- :mod:`.samples`: from a bag to samples: :func:`read_joint_stream` (the JointState samples of
  any robot's bag, mapped by joint name) and the report's series, aligned by stamp;
- :mod:`.run_bag`: :func:`write_run_bag`, an offline closed-loop run as the bag the ROS system
  would have recorded;
- :mod:`.run_config`: the bag's run configuration (the ``almega_fto_ros`` Metadata record):
  :func:`params_yaml` for its writers, :func:`run_parameters`, its one reader.

The names below are imported on first use (PEP 562): a node that needs only :mod:`.cdr`,
:mod:`.schema` or :mod:`.writer` imports none of the bag reader's dependencies
(mcap-ros2-support, tqdm) by importing this package.
"""

import importlib
from typing import Any

_WHERE = {
    'BagError': 'reader', 'BagMessage': 'reader', 'BagReader': 'reader', 'read_bag': 'reader',
    'read_metadata': 'reader', 'ReadStats': 'reader',
    'write_run_bag': 'run_bag',
    'METADATA_KEYS': 'run_config', 'params_yaml': 'run_config', 'run_parameters': 'run_config',
    'bag_files': 'samples', 'JointMap': 'samples', 'JointStream': 'samples',
    'parse_time_bound': 'samples', 'progress': 'samples', 'read_joint_stream': 'samples',
    'SampleError': 'samples',
    'message_schema': 'schema', 'MessageSchema': 'schema', 'SchemaBuilder': 'schema',
    'SchemaError': 'schema',
    'BagWriter': 'writer', 'header_stamp_ns': 'writer', 'OfferedQos': 'writer',
    'offered_qos_yaml': 'writer',
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    """Import the submodule that defines ``name`` and return it (module attribute hook)."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f'.{module}', __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list:
    """List the lazily imported names with the module's own."""
    return sorted(set(globals()) | set(_WHERE))
