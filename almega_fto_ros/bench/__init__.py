"""ROS benchmark helpers: floor nodes (the message graph without numerics) and the container.

- :mod:`.floor_nodes`: rclpy nodes that publish and receive exactly the messages of the
  simulator, controller, observer and recorder, with empty callbacks (the FLOOR of
  ``bench_ros``), plus a bare one-hop JointState relay for the latency reference;
- :mod:`.composed`: a container that runs several nodes (ours or the floor's) in one process
  on one ``SingleThreadedExecutor`` (ROS 2 composition).
"""
