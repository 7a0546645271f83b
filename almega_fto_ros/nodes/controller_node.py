"""``effort_controller``: joint-space tracking controller on ROS 2.

Subscribes ``joint_states`` (relative names: ``/joint_states`` in the root namespace; mapped
by joint name) and, only while ``compensate_disturbance`` is on, the observer's stamped
estimate ``estimate_topic`` (``fto_observer/external_joint_torques``); publishes
``~/commands`` (``/effort_controller/commands``: Float64MultiArray in ``joint_names`` order,
ros2_control's JointGroupEffortController convention). The model as the observer's
(:func:`~almega_fto_ros.nodes.common.model_source`).

The compensation input is the stamped JointState rather than the unstamped Float64MultiArray
``/fto_observer/external_torque``: the stamp lets the controller pair each state with the
estimate computed from it (lockstep: it waits for exactly that estimate; real time: it uses the
newest estimate not older than ``compensation_timeout``).

A state whose stamp is earlier than the previous one starts a new session (a restarted
simulator begins again at t = 0): the controller clears its integral state and every held
estimate (an estimate of the old session must never compensate a state of the new one), logs
it and counts it in diagnostics (``restarts_detected``).
"""

from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from ..core import params as P
from ..core.scenario import build_controller, build_model
from ..errors import AlmegaFtoError, MessageError
from .common import (OK, STATE_QOS, WARN, FastLane, RawStamped, Rejects, declare_schema,
                     diagnostics_message, model_source, qos, quiet_events, reject_runtime_change,
                     run_node, steady_timer)
from .conversions import NS, JointStateMapper, stamp_to_ns

EXTRA = [
    P.ParamSpec('mode', 'realtime', 'realtime or lockstep (pair each state with its estimate)',
                True, choices=('realtime', 'lockstep')),
    P.ParamSpec('compensation_timeout', 0.05, 'Real time: ignore estimates older than this '
                '[s]', minimum=0.0),
    P.ParamSpec('sensor_data_qos', False, 'Subscribe to the state best-effort', True),
    P.ParamSpec('estimate_topic', 'fto_observer/external_joint_torques', "The observer's "
                'stamped estimate (sensor_msgs/JointState, effort) for compensate_disturbance',
                True),
]


class EffortController(Node):
    """The controller node; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('effort_controller')
        self.p = model_source(self, declare_schema(self, P.CONTROLLER, EXTRA), P.CONTROLLER)
        self.model = build_model(self.p)
        self.ctrl = build_controller(self.p, self.model)
        self.n = self.model.n
        self.mapper = JointStateMapper(self.model.joint_names)
        self.est_mapper = JointStateMapper(self.model.joint_names)
        self.lockstep = self.p['mode'] == 'lockstep'
        self.rejects = Rejects(self)
        self.pub = self.create_publisher(Float64MultiArray, '~/commands', STATE_QOS,
                                         event_callbacks=quiet_events())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.fast_lane = FastLane([self.create_subscription(  # raw: JointStateMapper.convert_cdr
            JointState, 'joint_states', self.on_state, qos(self.p['sensor_data_qos']),
            raw=True)])
        self.sub_estimate = None  # only while compensating: a take costs ~0.3 ms per message
        self.subscribe_estimates(self.ctrl.compensate)
        dims = [MultiArrayDimension(label='joints', size=self.n, stride=self.n)]
        self.raw_command = RawStamped(  # published as CDR bytes (common.RawStamped)
            lambda x: Float64MultiArray(layout=MultiArrayLayout(dim=dims), data=x), self.n,
            stamped=False)
        self.pending: Optional[tuple] = None
        self.estimates: dict = {}
        self.last_estimate: Optional[tuple] = None
        self.last_ns: Optional[int] = None
        self.commands = 0
        self.states = 0
        self.restarts_detected = 0
        self.add_on_set_parameters_callback(self.on_set_parameters)
        steady_timer(self, 1.0, self.publish_diagnostics)

    def on_state(self, data: bytes) -> None:
        """Compute and publish the command for a state (its CDR bytes; lockstep with
        compensation: once its estimate is here)."""
        try:
            ns, q, v, _ = self.mapper.convert_cdr(data)
        except MessageError as exc:
            self.rejects('joint_states', str(exc))
            return
        self.states += 1
        if self.last_ns is not None and ns < self.last_ns:
            self.new_session(ns)
        if self.ctrl.compensate and self.lockstep:
            self.pending = (ns, q, v)
            self.try_pending()
            return
        tau_hat = None
        if self.ctrl.compensate and self.last_estimate is not None:
            est_ns, est = self.last_estimate
            if 0 <= ns - est_ns <= self.p['compensation_timeout'] * NS:
                tau_hat = est
        self.command(ns, q, v, tau_hat)

    def new_session(self, ns: int) -> None:
        """Forget the old stream: integral state, held estimates, the previous stamp.

        Args:
            ns: Stamp of the first state of the new session [ns].
        """
        self.restarts_detected += 1
        self.get_logger().warn(
            f'state stamp went back from {self.last_ns / NS:g} s to {ns / NS:g} s '
            '(simulator restarted?): controller state and held estimates cleared')
        self.ctrl.reset()
        # Estimates stamped after the new state belong to the old session; one of the new
        # session (the observer may answer the new state before this callback) is kept.
        self.estimates = {k: v for k, v in self.estimates.items() if k <= ns}
        if self.last_estimate is not None and self.last_estimate[0] > ns:
            self.last_estimate = None
        self.pending = None
        self.last_ns = None

    def on_estimate(self, msg: JointState) -> None:
        """Keep the newest estimate (and, in lockstep, match it to the pending state)."""
        if not self.ctrl.compensate:
            return
        try:
            ns = stamp_to_ns(msg.header.stamp)
            idx = self.est_mapper.index(msg.name)
            est = self.est_mapper.field(msg, 'effort', idx, True)
        except MessageError as exc:
            self.rejects('external_joint_torques', str(exc))
            return
        self.last_estimate = (ns, est)
        if self.lockstep:
            self.estimates[ns] = est
            self.try_pending()

    def try_pending(self) -> None:
        """Lockstep: answer the pending state when its estimate has arrived."""
        if self.pending is None:
            return
        ns, q, v = self.pending
        est = self.estimates.pop(ns, None)
        if est is None:
            return
        for old in [k for k in self.estimates if k < ns]:
            del self.estimates[old]
        self.pending = None
        self.command(ns, q, v, est)

    def command(self, ns: int, q, v, tau_hat) -> None:
        """Run one controller cycle and publish the command."""
        dt = 0.0 if self.last_ns is None else max(ns - self.last_ns, 0) / NS
        self.last_ns = ns
        tau = self.ctrl.cycle(ns / NS, q, v, dt, tau_hat)
        self.pub.publish(self.raw_command(tau.tolist()))
        self.commands += 1

    def on_set_parameters(self, params) -> SetParametersResult:
        """Validate and apply run-time gain changes."""
        failed = reject_runtime_change(params, {s.name for s in P.SCHEMA[P.CONTROLLER] + EXTRA
                                                if s.read_only})
        if failed:
            return failed
        gains = {p.name: p.value for p in params if p.name in ('kp', 'kd', 'ki')}
        try:
            if gains:
                self.ctrl.set_gains(**gains)
        except AlmegaFtoError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            if p.name == 'feedforward':
                self.ctrl.feedforward = bool(p.value)
            elif p.name == 'compensate_disturbance':
                self.ctrl.compensate = bool(p.value)
                self.subscribe_estimates(self.ctrl.compensate)
        return SetParametersResult(successful=True)

    def subscribe_estimates(self, on: bool) -> None:
        """Subscribe to the observer's stamped estimate while compensating, else not."""
        if on and self.sub_estimate is None:
            self.sub_estimate = self.create_subscription(
                JointState, self.p['estimate_topic'], self.on_estimate, STATE_QOS)
            self.fast_lane.add(self.sub_estimate)
        elif not on and self.sub_estimate is not None:
            self.fast_lane.remove(self.sub_estimate)
            self.destroy_subscription(self.sub_estimate)
            self.sub_estimate = None
            self.estimates.clear()
            self.last_estimate = None

    def publish_diagnostics(self) -> None:
        """Publish the ~1 Hz status."""
        level = WARN if self.rejects.total else OK
        self.pub_diag.publish(diagnostics_message(self, level, 'running', {
            'states_received': self.states, 'commands_published': self.commands,
            'rejected_inputs': self.rejects.total,
            'restarts_detected': self.restarts_detected,
            'compensation': self.ctrl.compensate,
            'kp': np.array2string(self.ctrl.kp, precision=4),
        }))


def main(args=None) -> int:
    """Entry point of ``ros2 run almega_fto_ros effort_controller``."""
    return run_node(EffortController, args)


if __name__ == '__main__':
    raise SystemExit(main())
