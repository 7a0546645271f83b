"""Quality of service of the nodes' topics: the state/estimate profiles, the
``robot_description`` topic and its profile, publishers without QoS-event handlers."""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

#: State, commands and estimates: reliable, keep-last, as `ros2 topic echo` subscribes.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE)
#: ``robot_description``: reliable, transient-local, depth 1, as robot_state_publisher offers it.
DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The topic of the URDF (relative: ``/robot_description`` in the root namespace, as
#: robot_state_publisher names it).
DESCRIPTION_TOPIC = 'robot_description'


def qos(sensor_data: bool) -> QoSProfile:
    """Return the state/estimate QoS: reliable depth 100, or sensor-data (best effort)."""
    return qos_profile_sensor_data if sensor_data else STATE_QOS


def quiet_events():
    """Return publisher event callbacks without rclpy's default QoS-event handlers (each is
    one more entity in every executor pass); for the per-state outputs, whose QoS is reliable
    and volatile, which every subscriber can match."""
    from rclpy.event_handler import PublisherEventCallbacks
    return PublisherEventCallbacks(use_default_callbacks=False)
