"""The FLOOR of the ROS benchmark: our message graph with empty callbacks (no numerics).

Each class publishes and subscribes exactly what its counterpart in :mod:`almega_fto_ros.nodes`
does, with the same topic names, message types and sizes (three joints), the same QoS
(:data:`~almega_fto_ros.nodes.qos.STATE_QOS`) and the same 1 Hz ``/diagnostics`` status,
but without any computation: a callback fills a preallocated message and publishes it. The
difference between a run of our nodes and a run of these at the same rate is therefore what
the numerics and the message conversion cost, and the floor itself is what rclpy costs for the
graph on this machine.

====================  =============================  =========================================
floor node            stands for                     per control step
====================  =============================  =========================================
``floor_sim``         ``almega_sim`` (real time)     timer: publish ``/joint_states`` and
                                                     ``/almega_sim/true_disturbance``; receive
                                                     one ``/effort_controller/commands``
``floor_relay``       ``effort_controller``          receive the state, publish the command;
                                                     receive the observer's
                                                     ``external_joint_torques`` (the controller
                                                     always subscribes to it)
``floor_observer``    ``fto_observer``               receive the state, publish
                                                     Float64MultiArray + JointState +
                                                     WrenchStamped + Bool
``floor_recorder``    ``mcap_recorder``              raw subscriptions to every per-sample
                                                     topic and ``/diagnostics``, empty callback
``bench_relay``       (latency reference)            receive ``/joint_states``, republish it on
                                                     ``/bench/relayed_joint_states``
====================  =============================  =========================================

The counters in each node's diagnostics carry the same keys as ours (``steps``,
``states_published``, ``commands_received``, ``states_received``, ``commands_published``,
``updates``), so the benchmark reads both the same way. ``floor_sim`` also counts its deadline
overruns exactly from its timer: ``overruns`` (ticks that started more than one period late;
rcl then skips the slots already past) and ``missed_periods`` (the slots skipped).

Run them in :mod:`almega_fto_ros.bench.composed` (``--nodes floor_sim,...``).
"""

import time
from typing import Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension

from ..nodes.qos import STATE_QOS

#: The three joints of the research model (the floor messages have the same size as ours).
JOINTS = ['joint_1', 'joint_2', 'joint_3']
NS = 1_000_000_000
#: Per-sample topics of the system and their types (what the recorder sees per step).
PER_SAMPLE_TOPICS = {
    '/joint_states': JointState,
    '/almega_sim/true_disturbance': JointState,
    '/effort_controller/commands': Float64MultiArray,
    '/fto_observer/external_torque': Float64MultiArray,
    '/fto_observer/external_joint_torques': JointState,
    '/fto_observer/external_wrench': WrenchStamped,
    '/fto_observer/collision': Bool,
}
RELAYED_TOPIC = '/bench/relayed_joint_states'


class _FloorNode(Node):
    """Common part: the joint names and a 1 Hz ``/diagnostics`` status of counters."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.names: List[str] = list(self.declare_parameter('joint_names', JOINTS).value)
        self.n = len(self.names)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self.publish_diagnostics)

    def counters(self) -> Dict[str, object]:
        """Return the counters reported in the diagnostics."""
        return {}

    def publish_diagnostics(self) -> None:
        """Publish the counters (also called once more by the container on shutdown)."""
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
                                  message='floor', hardware_id='almega_fto_ros_bench')
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in self.counters().items()]
        arr.status = [status]
        self.pub_diag.publish(arr)


class FloorSim(_FloorNode):
    """Timer at ``rate_hz`` publishing the state and the ground truth; counts commands.

    Starts like ``almega_sim``: the first state waits until ``/joint_states`` has
    ``wait_subscribers`` subscribers and a command publisher exists, for ``start_settle``
    seconds.
    """

    def __init__(self) -> None:
        super().__init__('floor_sim')
        self.rate_hz = float(self.declare_parameter('rate_hz', 1000.0).value)
        self.wait_subscribers = int(self.declare_parameter('wait_subscribers', 2).value)
        self.start_settle = float(self.declare_parameter('start_settle', 0.5).value)
        self.period_ns = int(round(NS / self.rate_hz))
        self.pub_state = self.create_publisher(JointState, '/joint_states', STATE_QOS)
        self.pub_truth = self.create_publisher(JointState, '/almega_sim/true_disturbance',
                                               STATE_QOS)
        self.sub_command = self.create_subscription(
            Float64MultiArray, '/effort_controller/commands', self.on_command, STATE_QOS)
        self.state = JointState(name=self.names)
        self.truth = JointState(name=self.names)
        self.values = [0.0] * self.n
        self.steps = 0
        self.published = 0
        self.commands_received = 0
        self.missed_ticks = 0
        self.late_ticks = 0
        self.started = False
        self.matched_since: Optional[float] = None
        self.first_slot_ns: Optional[int] = None
        self.ticks = 0
        self.timer = self.create_timer(1.0 / self.rate_hz, self.on_tick)

    def on_command(self, msg: Float64MultiArray) -> None:
        """Count one command (nothing else)."""
        self.commands_received += 1

    def peers_ready(self) -> bool:
        """Return whether the subscribers and the command publisher stayed matched long enough."""
        if (self.pub_state.get_subscription_count() < self.wait_subscribers
                or self.sub_command.get_publisher_count() < 1):
            self.matched_since = None
            return False
        if self.matched_since is None:
            self.matched_since = time.monotonic()
        return time.monotonic() - self.matched_since >= self.start_settle

    def _count_slots(self) -> None:
        """Count overruns and skipped slots: the next scheduled call tells which slot this
        tick is (a tick more than one period late makes rcl skip at least one slot)."""
        until = self.timer.time_until_next_call()
        if until is None:
            return
        next_ns = self.get_clock().now().nanoseconds + until
        if self.first_slot_ns is None:
            self.first_slot_ns = next_ns
            return
        self.ticks += 1
        slot = int(round((next_ns - self.first_slot_ns) / self.period_ns))
        missed = slot - self.ticks
        if missed > self.missed_ticks:
            self.late_ticks += 1
            self.missed_ticks = missed

    def on_tick(self) -> None:
        """Publish one state and its ground truth (after the start handshake)."""
        if not self.started:
            if not self.peers_ready():
                return
            self.started = True
        else:
            self.steps += 1
        self._count_slots()
        ns = self.steps * self.period_ns
        msg = self.state
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, NS)
        msg.position, msg.velocity, msg.effort = self.values, self.values, self.values
        self.pub_state.publish(msg)
        truth = self.truth
        truth.header.stamp = msg.header.stamp
        truth.effort = self.values
        self.pub_truth.publish(truth)
        self.published += 1

    def counters(self) -> Dict[str, object]:
        """Return steps, states published, commands received and the missed slots."""
        return {'rate_hz': self.rate_hz, 'steps': self.steps, 'states_published': self.published,
                'commands_received': self.commands_received, 'overruns': self.late_ticks,
                'missed_periods': self.missed_ticks}


class FloorRelay(_FloorNode):
    """Answers each state with a Float64MultiArray command (like effort_controller, which
    subscribes to the estimates only while compensating, the default being off)."""

    def __init__(self) -> None:
        super().__init__('floor_relay')
        self.pub = self.create_publisher(Float64MultiArray, '/effort_controller/commands',
                                         STATE_QOS)
        self.create_subscription(JointState, '/joint_states', self.on_state, STATE_QOS)
        self.msg = Float64MultiArray()
        self.msg.layout.dim = [MultiArrayDimension(label='joints', size=self.n, stride=self.n)]
        self.msg.data = [0.0] * self.n
        self.states = 0
        self.commands = 0

    def on_state(self, msg: JointState) -> None:
        """Publish the (constant) command."""
        self.states += 1
        self.pub.publish(self.msg)
        self.commands += 1

    def counters(self) -> Dict[str, object]:
        """Return states received and commands published."""
        return {'states_received': self.states, 'commands_published': self.commands}


class FloorObserver(_FloorNode):
    """Publishes the observer's four outputs, stamped with the state's stamp, per state."""

    def __init__(self) -> None:
        super().__init__('floor_observer')
        self.pub_torque = self.create_publisher(Float64MultiArray, '/fto_observer/external_torque',
                                                STATE_QOS)
        self.pub_joint = self.create_publisher(JointState, '/fto_observer/external_joint_torques',
                                               STATE_QOS)
        self.pub_wrench = self.create_publisher(WrenchStamped, '/fto_observer/external_wrench',
                                                STATE_QOS)
        self.pub_collision = self.create_publisher(Bool, '/fto_observer/collision', STATE_QOS)
        self.create_subscription(JointState, '/joint_states', self.on_state, STATE_QOS)
        self.torque = Float64MultiArray()
        self.torque.layout.dim = [MultiArrayDimension(label='joints', size=self.n,
                                                      stride=self.n)]
        self.values = [0.0] * self.n
        self.joint = JointState(name=self.names)
        self.wrench = WrenchStamped()
        self.wrench.header.frame_id = 'base_link'
        self.collision = Bool()
        self.updates = 0

    def on_state(self, msg: JointState) -> None:
        """Publish the four (constant) outputs with the state's stamp."""
        self.updates += 1
        self.torque.data = self.values
        self.pub_torque.publish(self.torque)
        self.joint.header.stamp = msg.header.stamp
        self.joint.effort = self.values
        self.pub_joint.publish(self.joint)
        self.wrench.header.stamp = msg.header.stamp
        self.pub_wrench.publish(self.wrench)
        self.pub_collision.publish(self.collision)

    def counters(self) -> Dict[str, object]:
        """Return the number of states answered."""
        return {'updates': self.updates}


class FloorRecorder(_FloorNode):
    """Raw subscriptions (as ``mcap_recorder``: reliable, depth 1000, with message info) to
    every per-sample topic and ``/diagnostics``; the callbacks only count."""

    def __init__(self) -> None:
        super().__init__('floor_recorder')
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.counts: Dict[str, int] = {}
        topics = dict(PER_SAMPLE_TOPICS, **{'/diagnostics': DiagnosticArray})
        for topic, mtype in topics.items():
            self.counts[topic] = 0
            self.create_subscription(mtype, topic, self._callback(topic), profile, raw=True)

    def _callback(self, topic: str):
        counts = self.counts

        def on_message(data: bytes, info: dict) -> None:
            counts[topic] += 1
        return on_message

    def counters(self) -> Dict[str, object]:
        """Return the messages received per topic (``recorded[<topic>]``)."""
        return {f'recorded[{t}]': c for t, c in self.counts.items()}


class BenchRelay(_FloorNode):
    """The bare one-hop relay of the latency reference: JointState in, the same message out."""

    def __init__(self) -> None:
        super().__init__('bench_relay')
        self.pub = self.create_publisher(JointState, RELAYED_TOPIC, STATE_QOS)
        self.create_subscription(JointState, '/joint_states', self.on_state, STATE_QOS)
        self.relayed = 0

    def on_state(self, msg: JointState) -> None:
        """Republish the message as received."""
        self.pub.publish(msg)
        self.relayed += 1

    def counters(self) -> Dict[str, object]:
        """Return the number of messages relayed."""
        return {'relayed': self.relayed}
