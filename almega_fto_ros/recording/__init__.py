"""rosbag2-convention MCAP recording: schemas, the bag writer and the bag reader (no rclpy).

- :mod:`.schema`: the ``ros2msg`` schema text of a message type, from the installed .msg files;
- :mod:`.writer`: :class:`BagWriter`, an MCAP writer with rosbag2's layout (profile ``ros2``,
  ``cdr`` channels with ``offered_qos_profiles``, zstd chunks, indexes, statistics);
- :mod:`.reader`: :func:`read_bag`, a decoding reader for ours and rosbag2's bags that recovers
  what a truncated (killed) recording holds.
"""

from .reader import BagError, BagMessage, BagReader, read_bag, read_metadata, ReadStats
from .schema import message_schema, MessageSchema, SchemaBuilder, SchemaError
from .writer import BagWriter, header_stamp_ns, OfferedQos, offered_qos_yaml

__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'MessageSchema', 'OfferedQos',
           'ReadStats', 'SchemaBuilder', 'SchemaError', 'header_stamp_ns', 'message_schema',
           'offered_qos_yaml', 'read_bag', 'read_metadata']
