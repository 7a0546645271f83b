"""The topics of the ROS graph a recording or relaying node takes: which, with what QoS.

Shared by ``mcap_recorder`` and ``live``: both subscribe every wanted topic that has a
publisher, raw (the CDR bytes as received), with the QoS that matches every publisher, and pick
up topics that appear later.
"""

from typing import Dict, Iterable, List, Optional, Set, Tuple

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo

from .conversions import GLOBAL_TOPICS


def request_qos(publishers: List[TopicEndpointInfo], depth: int) -> QoSProfile:
    """Return the subscription QoS that matches every publisher (rosbag2's adaptation).

    Reliable only if every publisher is reliable, transient-local only if every publisher is;
    keep-last ``depth``.

    Args:
        publishers: The publishers' endpoint info (may be empty: reliable, volatile).
        depth: Keep-last depth.

    Returns:
        The QoS profile to subscribe with.
    """
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = bool(publishers) and all(
        p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def import_type(type_name: str):
    """Return the Python message class of ``pkg/msg/Type`` (needed to create a subscription).

    Raises:
        ImportError, AttributeError, ValueError: The type is unknown or the name malformed.
    """
    package, folder, name = type_name.split('/')
    module = __import__(f'{package}.{folder}', fromlist=[name])
    return getattr(module, name)


class GraphTopics:
    """Finds the graph's topics a node should take, once each.

    Args:
        node: The node whose graph view is used (its namespace decides the default set).
        topics: Topics wanted (resolved in the node's namespace); empty for every topic that
            has a publisher (in a namespace: every topic under it, and :data:`GLOBAL_TOPICS`).
        exclude: Topics never taken (the node's own outputs).
    """

    def __init__(self, node: Node, topics: Iterable[str] = (),
                 exclude: Iterable[str] = ()) -> None:
        self._node = node
        self.wanted: Optional[Set[str]] = (
            {node.resolve_topic_name(t) for t in topics} if topics else None)
        namespace = node.get_namespace()
        self._prefix = namespace.rstrip('/') + '/' if namespace != '/' else None
        self._done: Set[str] = {node.resolve_topic_name(t) for t in exclude}

    def new(self) -> List[Tuple[str, str, List[TopicEndpointInfo]]]:
        """Return ``(topic, type name, publishers)`` of every wanted topic not returned yet
        that has a publisher now (a topic with several types is logged once and skipped)."""
        result = []
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self._done:
                continue
            if self.wanted is not None and topic not in self.wanted:
                continue
            if (self.wanted is None and self._prefix is not None
                    and not topic.startswith(self._prefix) and topic not in GLOBAL_TOPICS):
                continue  # another namespace's system
            if len(types) != 1:
                self._node.get_logger().error(
                    f'not taking {topic}: it has several types {types}')
                self._done.add(topic)
                continue
            publishers = self._node.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # known only from a subscriber: wait for a publisher (and its QoS)
            self._done.add(topic)
            result.append((topic, types[0], publishers))
        return result

    def missing(self, taken: Dict[str, object]) -> List[str]:
        """Return the wanted topics (if listed) that are not in ``taken``, sorted."""
        return sorted(t for t in (self.wanted or ()) if t not in taken)
