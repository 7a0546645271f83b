"""rosbag2-convention MCAP recording: schemas, the bag writer and the bag reader (no rclpy).

- :mod:`.schema`: the ``ros2msg`` schema text of a message type, from the installed .msg files;
- :mod:`.writer`: :class:`BagWriter`, an MCAP writer with rosbag2's layout (profile ``ros2``,
  ``cdr`` channels with ``offered_qos_profiles``, zstd chunks, indexes, statistics);
- :mod:`.reader`: :func:`read_bag`, a decoding reader for ours and rosbag2's bags that recovers
  what a truncated (killed) recording holds;
- :mod:`.samples`: from a bag to samples: :func:`read_joint_stream` (the JointState samples of
  any robot's bag, mapped by joint name) and the report's series, aligned by stamp;
- :mod:`.run_bag`: :func:`write_run_bag`, an offline closed-loop run as the bag the ROS system
  would have recorded.
"""

from .reader import BagError, BagMessage, BagReader, read_bag, read_metadata, ReadStats
from .run_bag import write_run_bag
from .samples import (bag_files, JointMap, JointStream, parse_time_bound, progress,
                      read_joint_stream, SampleError)
from .schema import message_schema, MessageSchema, SchemaBuilder, SchemaError
from .writer import BagWriter, header_stamp_ns, OfferedQos, offered_qos_yaml

__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'JointMap', 'JointStream',
           'MessageSchema', 'OfferedQos', 'ReadStats', 'SampleError', 'SchemaBuilder',
           'SchemaError', 'bag_files', 'header_stamp_ns', 'message_schema', 'offered_qos_yaml',
           'parse_time_bound', 'progress', 'read_bag', 'read_joint_stream', 'read_metadata',
           'write_run_bag']
