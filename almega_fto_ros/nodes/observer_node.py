"""``fto_observer``: the disturbance observer and collision detector on ROS 2.

Subscribes ``joint_states`` (relative: ``/joint_states`` in the root namespace; mapped by
joint name, other joints such as a gripper's ignored, velocities optional) and, with
``torque_source: command``, ``command_topic`` (``effort_controller/commands``); publishes,
each stamped with the state's stamp it was computed from:

- ``~/external_joint_torques`` (sensor_msgs/JointState, effort only), with every state;
- ``~/external_torque`` (std_msgs/Float64MultiArray, ``layout.dim[0]`` labelled ``joints``)
  and ``~/external_wrench`` (geometry_msgs/WrenchStamped, ``base_frame``: the wrench the
  environment exerts on the robot at ``tool_frame``; force only for fewer than six axes), with
  each state, at most ``output_rate_hz`` (250 Hz: every state of the real-time default);
- ``~/collision`` (std_msgs/Bool, True while a collision is latched), with those and on every
  change. The detector runs on every state either way;
- while a contact is flagged, where the arm was hit: ``~/contact_point``, ``~/contact_force``
  and ``~/contact_markers`` at most ``localization.rate_hz``
  (:mod:`almega_fto_ros.nodes.contact_output`).

Lockstep start (:mod:`almega_fto_ros.nodes.lockstep`): with ``lockstep_readers`` (e.g.
``collision=2``, set by bringup) the first outputs of a session wait until each of those
outputs (``external_joint_torques``, ``external_torque``, ``external_wrench``, ``collision``)
has matched its readers, at most ``lockstep_match_timeout``.

The model: ``robot_description``, ``urdf_path`` or ``model``, else the URDF published on the
``robot_description`` topic (:func:`~almega_fto_ros.nodes.parameters.model_source`).

Service ``~/reset`` (std_srvs/Trigger) re-initialises the observer from the next state and
unlatches the detector. Service ``~/estimate_payload`` (std_srvs/Trigger) estimates the payload
at the tool from the last ``payload.estimate_window`` seconds at rest (no joint faster than
``payload.still_speed``), with the rest poses kept since the payload was last declared from
outside (:mod:`almega_fto_ros.core.identification.payload`); the response gives the mass and
centre of mass with their standard deviations and what the poses do not determine, and the node
applies them as ``payload.*`` (from the next state, as ``ros2 param set`` would) unless
``payload.estimate_apply`` is false. Refused, with the reason, while the arm moves, before
enough states arrived, or when the poses do not determine the mass.

``/diagnostics`` at 1 Hz: input rate, rejected inputs, last update age, collision state and
isolated joints, and the stream accounting below. The level is STALE
when no valid state arrived for ``input_timeout`` (the node publishes estimates only when a
state arrives, so none is published until fresh data comes).

Torque source (``torque_source``): ``effort`` uses JointState.effort (the torque applied over
the interval that ended at the stamp); ``command`` uses the last command received (zero-order
hold; saturation unknown). A stamp that goes backwards (simulator restarted) resets the
observer; a gap of more than ``max_gap`` seconds resets it too, a shorter gap is bridged with
the held torque over the whole gap. A state whose stamp jumps so is held back until the next
state shows whether the stream goes on from it (a restart, a gap) or from before it (one
corrupted stamp: rejected as ``outlier stamp``, counted in ``stamp_outliers``). A latched
collision is released only by ``~/reset``, never by a stamp, a gap or a restart. The step is
taken from the stamps; ``rate_hz`` 0 (the default) learns the nominal period from them.
States without velocities get q_dot from the positions (``velocity_filter``). These rules live
in :mod:`almega_fto_ros.core.estimation.stream`, which ``replay`` shares. The effort input is
converted to torque with ``effort_scale`` and ``effort_offset``.

Stream accounting (diagnostics): ``updates`` (valid states used), ``gaps`` (stamp steps of
more than one period, bridged or not), ``states_missed`` (the periods missing in those gaps:
states lost in the DDS queues when the input outruns the node, or never sent),
``gap_resets`` (gaps longer than ``max_gap``), ``restarts_detected`` (stamps that went
backwards) and ``resets`` (all re-initialisations, the reset service included). For a stream
of consecutive stamps, ``updates + states_missed`` equals the number of periods from the first
to the last state received (+1): what the middleware dropped is counted, never queued without
bound (the subscription's keep-last depth bounds the queue).
"""

import time
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from std_srvs.srv import Trigger

from ..core import params as P
from ..core.estimation.stream import EstimationStream
from ..core.estimation.kernel import describe as describe_kernel
from ..core.scenario import (OBSERVER_GAINS, OFF_THRESHOLD, build_detector, build_model,
                             build_observer, thresholds_set)
from ..core.estimation.wrench import WrenchEstimator
from ..core.identification.payload import bare, declared_parameters, PayloadEstimateError
from ..core.identification.payload_rest import RestEstimator
from ..errors import MessageError, ParameterError
from .contact_output import ContactOutput
from .conversions import NS, JointStateMapper, check_command_cdr
from .diagnostics import ERROR, OK, STALE, WARN, Rejects, diagnostics_message
from .executor import FastLane, run_node, steady_timer
from .lockstep import LockstepReaders
from .parameters import (PAYLOAD_NAMES, RuntimeParameters, declare_schema, model_source,
                         prepare_payload)
from .qos import STATE_QOS, qos, quiet_events
from .raw_messages import RawStamped, raw_wrench

GAIN_NAMES = {'K0', 'K1', 'K2', 'K3', 'alpha'}
#: The stream's run-time parameters, in :meth:`EstimationStream.configure`'s order.
STREAM_NAMES = ('max_gap', 'effort_scale', 'effort_offset')
#: The diagnostics message (WARN) of an observer without collision thresholds.
NO_THRESHOLDS = 'no collision thresholds for this arm: run calibrate'


class FtoObserver(Node):
    """The observer node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fto_observer', **kwargs)
        self.p = model_source(self, declare_schema(self, P.OBSERVER), P.OBSERVER)
        self.model = build_model(self.p)
        self.n = self.model.n
        self.names = list(self.model.joint_names)
        self.observer = build_observer(self.p, self.model)
        self.detector = build_detector(self.p, self.n)
        self.detecting = thresholds_set(self.p)
        self.wrench = WrenchEstimator(self.model, damping=self.p['wrench.damping'])
        self.stream = EstimationStream(self.observer, self.detector, self.p['rate_hz'],
                                       self.p['max_gap'], self.p['effort_scale'],
                                       self.p['effort_offset'], self.p['velocity_filter'])
        self.use_effort = self.p['torque_source'] == 'effort'
        self.mapper = JointStateMapper(self.names)
        self.rejects = Rejects(self)
        out_qos = qos(self.p['sensor_data_qos'])
        quiet = quiet_events()
        self.pub_torque = self.create_publisher(Float64MultiArray, '~/external_torque', out_qos,
                                                event_callbacks=quiet)
        self.pub_joint = self.create_publisher(JointState, '~/external_joint_torques', out_qos,
                                               event_callbacks=quiet)
        self.pub_wrench = self.create_publisher(WrenchStamped, '~/external_wrench', out_qos,
                                                event_callbacks=quiet)
        self.pub_collision = self.create_publisher(Bool, '~/collision', out_qos,
                                                   event_callbacks=quiet)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.readers = LockstepReaders.from_params(self, {
            'external_joint_torques': self.pub_joint, 'external_torque': self.pub_torque,
            'external_wrench': self.pub_wrench, 'collision': self.pub_collision}, self.p)
        self.contact = ContactOutput.create(self, self.model, self.p, out_qos)
        self.fast_lane = FastLane([self.create_subscription(  # raw: JointStateMapper.convert_cdr
            JointState, 'joint_states', self.on_state, qos(self.p['sensor_data_qos']),
            raw=True)])
        if not self.use_effort:  # each subscription costs ~0.3 ms of CPU per message
            self.fast_lane.add(self.create_subscription(
                Float64MultiArray, self.p['command_topic'], self.on_command, STATE_QOS,
                raw=True))  # raw: conversions.check_command_cdr
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.rest = RestEstimator(bare(self.model), window=self.p['payload.estimate_window'],
                                  still_speed=self.p['payload.still_speed'])
        self.estimating = False     # True while ~/estimate_payload applies its own estimate
        self.create_service(Trigger, '~/estimate_payload', self.on_estimate_payload)
        self.runtime = self.runtime_parameters()
        # The per-state outputs are published as CDR bytes (raw_messages.RawStamped).
        dims = [MultiArrayDimension(label='joints', size=self.n, stride=self.n)]
        self.raw_torque = RawStamped(
            lambda x: Float64MultiArray(layout=MultiArrayLayout(dim=dims), data=x), self.n,
            stamped=False)
        self.raw_joint = RawStamped(lambda x: JointState(name=self.names, effort=x), self.n)
        self.raw_wrench = raw_wrench(self.model.base_frame)
        # std_msgs/Bool: the encapsulation header (little-endian plain CDR) and one byte
        self.raw_collision = {flag: b'\x00\x01\x00\x00' + bytes([flag]) for flag in (False, True)}
        self.command: Optional[np.ndarray] = None
        self.velocity_note = False
        rate = self.p['output_rate_hz']
        # a state's stamp may come up to a tenth of a period early (jitter): still on time
        self.output_period_ns = int(0.9e9 / rate) if rate > 0 else 0
        self.next_output_ns = -1
        self.last_stamp_ns = -1
        self.published_collision: Optional[bool] = None
        self.last_wall: Optional[float] = None
        self.updates_at_diag = 0
        self.state = self.detector.state
        steady_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(f"observer {self.p['observer']} on joints {self.names}: "
                               f'{describe_kernel()}')
        if not self.detecting:
            self.get_logger().warning(f'{NO_THRESHOLDS}: estimating with the collision detector '
                                      'off (collision.contact_threshold and '
                                      'collision.collision_threshold are not set)')

    # --- inputs ----------------------------------------------------------------------------

    def on_command(self, data: bytes) -> None:
        """Hold the last valid command (its CDR bytes; torque source ``command``)."""
        try:
            self.command = check_command_cdr(data, self.n)
        except MessageError as exc:
            self.rejects('command', str(exc), key=exc.kind)

    def on_state(self, data: bytes) -> None:
        """Update the observer from one state (its CDR bytes) and publish the estimates."""
        try:
            ns, q, v, effort = self.mapper.convert_cdr(data, need_effort=self.use_effort,
                                                       need_velocity=False)
        except MessageError as exc:
            self.rejects('joint_states', str(exc), key=exc.kind)
            return
        out = self.stream.push(ns, q, v, effort if self.use_effort else self.command,
                               convert=self.use_effort)
        if out.earlier is not None:       # a state held back for its stamp, decided now
            self.on_outcome(out.earlier)
        self.on_outcome(out)

    def on_outcome(self, out) -> None:
        """Log, count and publish what the stream did with one state (an ``Outcome``)."""
        for event in out.events:
            self.get_logger().warn(f'observer reset: {event}')
        if out.held:
            return
        if out.primed:
            if not self.velocity_note:
                self.velocity_note = True
                self.get_logger().info('joint states without velocities: q_dot from the '
                                       'positions (velocity_filter = '
                                       f"{self.p['velocity_filter']:g} s)")
            return
        if out.rejected:
            reason = {'no torque input yet': 'no command received yet (torque_source=command)',
                      'outlier stamp': f'outlier stamp {out.ns / NS:.9f} s (the next state '
                      'continued the stream before it)'}.get(out.rejected, out.rejected)
            self.rejects('joint_states', reason, key=out.rejected)
            return
        if out.initialised:
            self.get_logger().info(f'observer initialised from the state at t = '
                                   f'{out.ns / NS:g} s', throttle_duration_sec=1.0)
            self.rest.clear_window()      # the estimate starts with a transient
        self.rest.push(out.ns / NS, out.q, out.tau_hat)
        self.last_wall = time.monotonic()
        self.state = out.detector
        self.publish(out.ns, out.q, out.tau_hat)

    def publish(self, ns: int, q, tau_hat) -> None:
        """Publish the outputs of one estimate: ``~/external_joint_torques`` always, the array,
        the wrench and the flag at ``output_rate_hz``, the flag also when it changes."""
        values = tau_hat.tolist()
        restarted = ns < self.last_stamp_ns
        if restarted:
            self.readers.rearm()
        self.readers.wait()   # lockstep: a session's first outputs wait for their readers
        self.pub_joint.publish(self.raw_joint(values, ns=ns))
        self.last_stamp_ns = ns
        flag = bool(self.state.collision)
        due = ns >= self.next_output_ns or restarted
        if due:
            self.next_output_ns = ns + self.output_period_ns
            self.pub_torque.publish(self.raw_torque(values))
            self.pub_wrench.publish(self.raw_wrench(self.wrench.wrench(q, tau_hat).tolist(),
                                                    ns=ns))
        if due or flag != self.published_collision:
            self.published_collision = flag
            self.pub_collision.publish(self.raw_collision[flag])
        if self.contact is not None:
            self.contact.update(ns, q, tau_hat, self.state)

    def on_reset(self, request, response):
        """``~/reset``: re-initialise the observer and unlatch the collision flag."""
        self.stream.reset()
        self.state = self.detector.state
        self.get_logger().warn('observer reset: reset service')
        response.success = True
        response.message = 'observer re-initialises from the next state; collision unlatched'
        return response

    def on_estimate_payload(self, request, response):
        """``~/estimate_payload``: the payload from the last ``payload.estimate_window`` at
        rest and the rest poses kept (:class:`~..core.identification.payload_rest.RestEstimator`),
        applied as ``payload.*`` unless ``payload.estimate_apply`` is false; refused with the
        reason while the arm moves, before states arrive, or when ill-conditioned."""
        try:
            est = self.rest.estimate(declared_parameters(self.model.payload))
            payload = est.payload()
        except (PayloadEstimateError, ParameterError) as exc:
            response.success = False
            response.message = f'refused: {exc}'
            self.get_logger().warn(f'estimate_payload {response.message}')
            return response
        text = f'{est.summary()} ({est.poses} pose(s))'
        if self.p['payload.estimate_apply']:
            self.estimating = True
            try:
                result = self.set_parameters_atomically([
                    Parameter(name, value=value) for name, value in payload.values().items()])
            finally:
                self.estimating = False
            if not result.successful:
                response.success = False
                response.message = f'refused: {text}; not applied: {result.reason}'
                return response
            text += '; applied as payload.* from the next state'
        else:
            text += '; not applied (payload.estimate_apply is false)'
        response.success = True
        response.message = text
        self.get_logger().info(f'estimate_payload: {text}')
        return response

    def runtime_parameters(self) -> RuntimeParameters:
        """The run-time changes (all or nothing, :class:`.parameters.RuntimeParameters`): the
        observer's gains, the collision thresholds (both 0: the detector off, as at start),
        the gap rule and the effort conversion, the wrench damping, ``input_timeout`` and the
        payload (``payload.*``, :meth:`set_payload`)."""
        runtime = RuntimeParameters(self, P.OBSERVER, self.p)
        runtime.rule(GAIN_NAMES, self.prepare_gains)
        runtime.rule([s.name for s in P.OBSERVER_PARAMS if s.name.startswith('collision.')],
                     self.prepare_thresholds)
        runtime.rule(STREAM_NAMES, self.prepare_stream)
        runtime.rule(['wrench.damping'], self.prepare_wrench)
        runtime.rule(['input_timeout'], lambda values, changed: None)
        runtime.rule(PAYLOAD_NAMES, prepare_payload(P.OBSERVER, self.set_payload))
        runtime.rule(['payload.estimate_window', 'payload.still_speed'], self.prepare_rest)
        runtime.rule(['payload.estimate_apply'], lambda values, changed: None)
        return runtime

    def prepare_rest(self, values, changed):
        """Validate the rest estimate's window and stillness bound; return the step that sets
        them (the poses kept stay)."""
        checked = RestEstimator(self.rest.model, window=values['payload.estimate_window'],
                                still_speed=values['payload.still_speed'], capacity=1)

        def apply():
            self.rest.window, self.rest.still_speed = checked.window, checked.still_speed
        return apply

    def set_payload(self, payload) -> None:
        """Use ``payload`` in the model from the next state on: the observer's state is
        re-anchored at the last state (``Observer.set_payload``: the estimate continues, no
        flag from the change itself); the detector, and a latched collision, are untouched."""
        self.observer.set_payload(payload)
        # the window mixed two models; a payload declared from outside is a new part
        self.rest.clear_window()
        if not self.estimating:
            self.rest.poses.clear()
        self.get_logger().info(f'payload {payload.mass:g} kg at {payload.com.tolist()} m in '
                               f'{self.model.tool_frame} from the next state')

    def prepare_gains(self, values, changed):
        """Validate the observer's gains among ``values``; return the step that sets them
        (None when the request changes none of this observer's gains)."""
        own = OBSERVER_GAINS[self.p['observer']]
        if not changed & set(own):
            return None
        gains = self.observer.check_gains(**{g: values[g] for g in own if g in changed})
        return lambda: self.observer.set_gains(**gains)

    def prepare_thresholds(self, values, changed):
        """Validate the detector's thresholds among ``values`` as at start (both levels 0:
        off); return the step that sets them."""
        on = thresholds_set(values)
        level = (lambda name: values[name]) if on else (lambda name: OFF_THRESHOLD)
        checked = self.detector.check_thresholds(
            level('collision.contact_threshold'), level('collision.collision_threshold'),
            values['collision.hysteresis_ratio'], values['collision.min_duration'])

        def apply():
            self.detector.set_thresholds(*checked)
            self.detecting = on
        return apply

    def prepare_stream(self, values, changed):
        """Validate the gap rule and the effort conversion; return the step that sets them."""
        checked = self.stream.check_config(*(values[k] for k in STREAM_NAMES))
        return lambda: self.stream.configure(*checked)

    def prepare_wrench(self, values, changed):
        """Build the wrench estimator with the new damping; return the step that installs
        it."""
        wrench = WrenchEstimator(self.model, damping=values['wrench.damping'])

        def apply():
            self.wrench = wrench
        return apply

    def publish_diagnostics(self) -> None:
        """Publish the ~1 Hz status."""
        age = None if self.last_wall is None else time.monotonic() - self.last_wall
        st = self.stream
        rate = st.updates - self.updates_at_diag
        self.updates_at_diag = st.updates
        if age is None or age > self.p['input_timeout']:
            level, message = STALE, 'no fresh state'
        elif self.state.collision:
            level, message = ERROR, f'collision latched (joints {self.state.collision_joints})'
        elif self.rejects.total:
            level, message = WARN, f'{self.rejects.total} inputs rejected'
        elif not self.detecting:
            level, message = WARN, NO_THRESHOLDS
        else:
            level, message = OK, 'estimating'
        self.pub_diag.publish(diagnostics_message(self, level, message, {
            'observer': self.p['observer'], 'detector': 'on' if self.detecting else 'off',
            'input_rate_hz': rate, 'updates': st.updates,
            'rejected_inputs': self.rejects.total, 'resets': st.resets,
            'gaps': st.gaps, 'states_missed': st.states_missed,
            'gap_resets': st.gap_resets, 'restarts_detected': st.restarts_detected,
            'stamp_outliers': st.stamp_outliers,
            'last_update_age_s': 'never' if age is None else f'{age:.3f}',
            'collision': self.state.collision, 'contact': self.state.contact,
            'collision_joints': self.state.collision_joints,
            'isolated_link': self.state.isolated_link,
            **(self.contact.diagnostics() if self.contact is not None else {}),
            **self.readers.diagnostics(),
            **{f'rejected[{k}]': c for k, c in self.rejects.counts.items()},
        }))


def main(args=None) -> int:
    """Entry point of ``ros2 run almega_fto_ros fto_observer``."""
    return run_node(FtoObserver, args)


if __name__ == '__main__':
    raise SystemExit(main())
