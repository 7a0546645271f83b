"""``effort_controller``: joint-space tracking controller on ROS 2.

Subscribes ``joint_states`` (relative names: ``/joint_states`` in the root namespace; mapped
by joint name) and, only while ``compensate_disturbance`` is on, the observer's stamped
estimate ``estimate_topic`` (``fto_observer/external_joint_torques``); publishes
``~/commands`` (``/effort_controller/commands``: Float64MultiArray in ``joint_names`` order,
ros2_control's JointGroupEffortController convention). The model as the observer's
(:func:`~almega_fto_ros.nodes.parameters.model_source`).

The compensation input is the stamped JointState rather than the unstamped Float64MultiArray
``/fto_observer/external_torque``: the stamp lets the controller pair each state with the
estimate computed from it (lockstep: it waits for exactly that estimate; real time: it uses the
newest estimate not older than ``compensation_timeout``).

Collision reaction (core/control/reaction.py, ``reaction.*``): with a strategy other than ``none``
(or a real-arm action) the controller subscribes the observer's collision flag
``reaction.flag_topic`` (``fto_observer/collision``, std_msgs/Bool) and, from the first state after
its rising edge, answers with the strategy's law (the reflex also takes the stamped estimate). It
publishes its reaction state on ``~/reaction`` (diagnostic_msgs/DiagnosticArray, stamped with the
state that changed it: ``mode``, ``flag_time``, ``reaction_time``, ``flag_to_reaction_ms``,
``reactions``) on every change, and the same in ``/diagnostics``. Service ``~/reset``
(std_srvs/Trigger) ends a latched reaction.

Real-arm action, on a new collision (the rising edge of the flag while not engaged: once per
collision, not again until ``~/reset`` when latched): call ``reaction.service`` (a
std_srvs/Trigger or SetBool, e.g. a driver's stop or a controller switch) and/or publish
std_msgs/Empty on ``reaction.stop_topic``. Each outcome of the call is counted
(``actions_*`` in ``~/reaction`` and ``/diagnostics``) and every failure logged, with ERROR in
``/diagnostics`` from then on: the service absent ``reaction.service_timeout`` after the
collision (``unavailable``; it is still called once it appears), a call unanswered for as
long (``timed_out``; the request is dropped), an answer with ``success`` false or an error
(``failed``). The flag-to-reaction time is measured from the
newest state received when the flag arrived to the state answered by the first reaction
command. None of this is a safety function: it runs in a non-real-time process on a
best-effort flag (README, "Collision reaction").

Lockstep start (:mod:`almega_fto_ros.nodes.lockstep`): with ``lockstep_readers``
(``commands=N``, set by bringup) the first command of a session waits until ``~/commands`` has
matched its N readers (the simulator, the recorder, the observer with ``torque_source:
command``), at most ``lockstep_match_timeout``. A lockstep state held for the observer's
estimate or flag says so: ``lockstep_waiting`` in ``/diagnostics`` (with ``estimates_received``
and ``flags_received``), and once per state held ``lockstep.LOCKSTEP_STALL`` (10 s) a warning
``lockstep: no command for ... s, waiting for the observer's answer to the state at t = ...``.

A state whose stamp is earlier than the previous one starts a new session (a restarted
simulator begins again at t = 0): the controller clears its integral state and every held
estimate (an estimate of the old session must never compensate a state of the new one), logs
it and counts it in diagnostics (``restarts_detected``).
"""

import time
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from std_srvs.srv import SetBool, Trigger

from ..core import params as P
from ..core.scenario import build_model, build_reactive_controller
from ..errors import MessageError
from .conversions import NS, JointStateMapper
from .diagnostics import ERROR, OK, WARN, Rejects, diagnostics_message
from .executor import FastLane, run_node, steady_timer
from .lockstep import LOCKSTEP_STALL, LockstepReaders
from .parameters import (PAYLOAD_NAMES, RuntimeParameters, declare_schema, model_source,
                         prepare_payload)
from .qos import STATE_QOS, qos, quiet_events
from .raw_messages import RawStamped

#: The tracking gains, in :meth:`TrackingController.check_gains`'s order.
GAIN_NAMES = ('kp', 'kd', 'ki')


class EffortController(Node):
    """The controller node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('effort_controller', **kwargs)
        self.p = model_source(self, declare_schema(self, P.CONTROLLER), P.CONTROLLER)
        self.model = build_model(self.p)
        self.ctrl = build_reactive_controller(self.p, self.model)
        self.tracking = self.ctrl.tracking
        self.strategy = self.ctrl.config.strategy
        self.n = self.model.n
        self.mapper = JointStateMapper(self.model.joint_names)
        self.est_mapper = JointStateMapper(self.model.joint_names)
        self.lockstep = self.p['mode'] == 'lockstep'
        self.rejects = Rejects(self)
        self.pub = self.create_publisher(Float64MultiArray, '~/commands', STATE_QOS,
                                         event_callbacks=quiet_events())
        self.readers = LockstepReaders.from_params(self, {'commands': self.pub}, self.p)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.fast_lane = FastLane([self.create_subscription(  # raw: JointStateMapper.convert_cdr
            JointState, 'joint_states', self.on_state, qos(self.p['sensor_data_qos']),
            raw=True)])
        self.sub_estimate = None  # only while compensating: a take costs ~0.3 ms per message
        self.subscribe_estimates(self.wants_estimates())
        self.setup_reaction()
        dims = [MultiArrayDimension(label='joints', size=self.n, stride=self.n)]
        self.raw_command = RawStamped(  # published as CDR bytes (raw_messages.RawStamped)
            lambda x: Float64MultiArray(layout=MultiArrayLayout(dim=dims), data=x), self.n,
            stamped=False)
        self.pending: Optional[tuple] = None
        self.pending_since = 0.0        # monotonic time [s] the pending state came
        self.stall_reported = False
        self.estimates_received = 0
        self.flags_received = 0
        self.estimates: dict = {}
        self.last_estimate: Optional[tuple] = None
        self.last_ns: Optional[int] = None
        self.commands = 0
        self.states = 0
        self.restarts_detected = 0
        self.runtime = self.runtime_parameters()
        steady_timer(self, 1.0, self.publish_diagnostics)

    def on_state(self, data: bytes) -> None:
        """Compute and publish the command for a state (its CDR bytes; lockstep with
        compensation: once its estimate is here)."""
        try:
            ns, q, v, _ = self.mapper.convert_cdr(data)
        except MessageError as exc:
            self.rejects('joint_states', str(exc), key=exc.kind)
            return
        self.states += 1
        if self.last_ns is not None and ns < self.last_ns:
            self.new_session(ns)
        if self.lockstep and (self.tracking.compensate or self.sub_flag is not None):
            self.pending = (ns, q, v)
            self.pending_since, self.stall_reported = time.monotonic(), False
            self.try_pending()
            return
        tau_hat = None
        if self.wants_estimates() and self.last_estimate is not None:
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
        self.flags.clear()
        self.last_ns = None
        self.readers.rearm()

    def on_estimate(self, data: bytes) -> None:
        """Keep the newest estimate (its CDR bytes; in lockstep, match it to the pending
        state)."""
        if not self.wants_estimates():
            return
        try:
            msg = self.est_mapper.decode(data)
            ns = msg.stamp_ns
            idx = self.est_mapper.index(msg.name)
            est = self.est_mapper.field(msg, 'effort', idx, True)
        except MessageError as exc:
            self.rejects('external_joint_torques', str(exc), key=exc.kind)
            return
        self.last_estimate = (ns, est)
        self.estimates_received += 1
        if self.lockstep:
            self.estimates[ns] = est
            self.try_pending()

    def try_pending(self) -> None:
        """Lockstep: answer the pending state when its estimate (compensation, reflex) and its
        collision flag (a reaction) have arrived.

        A lockstep observer publishes the flag with every state, after its estimate
        (``output_rate_hz`` 0, as bringup sets it): the i-th flag of a session is the i-th
        state's, whichever of the two topics is delivered first.
        """
        if self.pending is None:
            return
        ns, q, v = self.pending
        est = None
        if self.wants_estimates():
            est = self.estimates.get(ns)
            if est is None:
                return
        if self.sub_flag is not None and not self.flags:
            return
        self.estimates.pop(ns, None)
        for old in [k for k in self.estimates if k < ns]:
            del self.estimates[old]
        self.pending = None
        if self.sub_flag is not None:
            self.take_flag(ns, self.flags.popleft())
        self.command(ns, q, v, est)

    def command(self, ns: int, q, v, tau_hat) -> None:
        """Run one controller cycle and publish the command."""
        dt = 0.0 if self.last_ns is None else max(ns - self.last_ns, 0) / NS
        self.last_ns = ns
        mode = self.ctrl.state.mode
        tau = self.ctrl.cycle(ns / NS, q, v, dt, tau_hat)
        self.readers.wait()   # lockstep: the first command waits for its readers
        self.pub.publish(self.raw_command(tau.tolist()))
        self.commands += 1
        if self.ctrl.state.mode != mode:
            self.publish_reaction(ns)

    def wants_estimates(self) -> bool:
        """Return whether the estimate is needed: compensation, or the reflex."""
        return self.tracking.compensate or self.strategy == 'reflex'

    def setup_reaction(self) -> None:
        """Create the flag subscription, ``~/reaction``, ``~/reset`` and the real-arm action."""
        p = self.p
        self.pub_reaction = self.create_publisher(DiagnosticArray, '~/reaction', 10)
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.action_client = None
        if p['reaction.service']:
            kind = SetBool if p['reaction.service_type'] == 'set_bool' else Trigger
            self.action_client = self.create_client(kind, p['reaction.service'])
            self.action_request = kind.Request()
            if kind is SetBool:
                self.action_request.data = bool(p['reaction.service_value'])
        self.pub_stop = (self.create_publisher(Empty, p['reaction.stop_topic'], 10)
                         if p['reaction.stop_topic'] else None)
        self.actions = {'sent': 0, 'failed': 0, 'succeeded': 0, 'timed_out': 0,
                        'unavailable': 0}
        self.action_due: Optional[float] = None  # monotonic time of a call not yet made
        self.action_missing_reported = False
        self.action_call = None   # (future, monotonic time sent) of the call not yet answered
        self.action_timeout = float(p['reaction.service_timeout'])
        if self.action_client is not None:
            steady_timer(self, 0.01, self.watch_action)
        self.sub_flag = None
        self.flags: deque = deque()   # lockstep: flags not yet paired with their state
        if self.strategy != 'none' or self.action_client is not None or self.pub_stop:
            # in the fast lane: the flag must be taken before the next state is answered
            self.sub_flag = self.create_subscription(Bool, p['reaction.flag_topic'],
                                                     self.on_flag, STATE_QOS)
            self.fast_lane.add(self.sub_flag)

    def on_flag(self, msg: Bool) -> None:
        """Take the observer's collision flag: lockstep, queued for its state; real time, for
        the newest state received."""
        self.flags_received += 1
        if self.lockstep:
            self.flags.append(bool(msg.data))
            self.try_pending()
            return
        self.take_flag(self.last_ns if self.last_ns is not None else 0, bool(msg.data))

    def take_flag(self, ns: int, flag: bool) -> None:
        """Give the flag of the state stamped ``ns`` [ns] to the controller; on a new
        collision fire the real-arm action."""
        if self.ctrl.flag(ns / NS, flag):
            self.get_logger().warn(f'collision flagged (state {ns / NS:.6f} s): reaction '
                                   f'{self.strategy}')
            self.act()
            self.publish_reaction(ns)

    def act(self) -> None:
        """The real-arm action: call the service and/or publish the stop command."""
        if self.pub_stop is not None:
            self.pub_stop.publish(Empty())
        if self.action_client is None:
            return
        if not self.action_client.service_is_ready():
            if self.action_due is None:
                self.get_logger().error(f"reaction service {self.p['reaction.service']} is "
                                        'not available: calling it once it is')
                self.action_due = time.monotonic()
                self.action_missing_reported = False
            return
        self.call_action()

    def call_action(self) -> None:
        """Send the reaction service's request (its answer: :meth:`on_acted`)."""
        self.action_due = None
        self.actions['sent'] += 1
        future = self.action_client.call_async(self.action_request)
        self.action_call = (future, time.monotonic())
        future.add_done_callback(self.on_acted)

    def watch_action(self) -> None:
        """Every 10 ms: call a reaction service that was absent at the collision once it is
        there; report it absent, or a call unanswered, ``reaction.service_timeout`` on."""
        now, timeout = time.monotonic(), self.action_timeout
        name = self.p['reaction.service']
        if self.action_due is not None:
            if self.action_client.service_is_ready():
                self.call_action()
            elif not self.action_missing_reported and now - self.action_due >= timeout:
                self.action_missing_reported = True
                self.actions['unavailable'] += 1
                self.get_logger().error(f'reaction service {name} still not available '
                                        f'{timeout:g} s after the collision: the arm was not '
                                        'stopped by it (calling it once it is)')
        if self.action_call is not None and now - self.action_call[1] >= timeout:
            future, _ = self.action_call
            self.action_call = None
            self.action_client.remove_pending_request(future)
            self.actions['timed_out'] += 1
            self.get_logger().error(f'reaction service {name} did not answer within '
                                    f'{timeout:g} s: the arm may not have stopped (request '
                                    'dropped)')

    def on_acted(self, future) -> None:
        """Log and count the answer of the reaction service (an answer after the timeout,
        whose request was dropped, is not taken)."""
        if self.action_call is None or self.action_call[0] is not future:
            return
        self.action_call = None
        try:
            response, why = future.result(), ''
        except Exception as exc:  # noqa: BLE001  (rclpy passes on what the call raised)
            response, why = None, f'{type(exc).__name__}: {exc}'
        ok = response is not None and bool(response.success)
        self.actions['succeeded' if ok else 'failed'] += 1
        if not ok:
            why = why or getattr(response, 'message', '') or 'no answer'
            self.get_logger().error(f"reaction service {self.p['reaction.service']} "
                                    f'failed: {why}')

    def on_reset(self, request, response):
        """``~/reset``: end the reaction (tracking from the next state)."""
        self.ctrl.reset()
        self.action_due = None
        self.publish_reaction(self.last_ns or 0)
        response.success = True
        response.message = 'reaction ended: tracking from the next state'
        return response

    def reaction_values(self) -> dict:
        """Return the reaction state as diagnostics key-values."""
        st = self.ctrl.state
        return {'reaction_strategy': self.strategy, 'reaction_mode': st.mode,
                'reaction_flag': st.flag, 'flag_time': st.flag_time,
                'reaction_time': st.reaction_time,
                'flag_to_reaction_ms': st.delay * 1e3, 'reactions': st.reactions,
                'reaction_latched': self.ctrl.config.latched,
                **{f'actions_{k}': v for k, v in self.actions.items()}}

    def publish_reaction(self, ns: int) -> None:
        """Publish ``~/reaction``, stamped with the state ``ns`` [ns] that changed it."""
        msg = DiagnosticArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), NS)
        msg.status = [DiagnosticStatus(
            level=OK, name=self.get_fully_qualified_name(), message=self.ctrl.state.mode,
            values=[KeyValue(key=k, value=str(v)) for k, v in self.reaction_values().items()])]
        self.pub_reaction.publish(msg)

    def runtime_parameters(self) -> RuntimeParameters:
        """The run-time changes (all or nothing, :class:`.parameters.RuntimeParameters`): the
        gains, ``feedforward``, ``compensate_disturbance`` (the estimate subscribed or not),
        ``compensation_timeout`` and the payload (``payload.*``: in the model terms M, C, G
        of the feedforward and the gravity compensation from the next state)."""
        runtime = RuntimeParameters(self, P.CONTROLLER, self.p)
        runtime.rule(GAIN_NAMES, self.prepare_gains)
        runtime.rule(['feedforward', 'compensate_disturbance'], self.prepare_switches)
        runtime.rule(['compensation_timeout'], lambda values, changed: None)
        runtime.rule(PAYLOAD_NAMES, prepare_payload(P.CONTROLLER, self.model.set_payload))
        return runtime

    def prepare_gains(self, values, changed):
        """Validate the gains among ``values``; return the step that sets them."""
        kp, kd, ki, _ = self.tracking.check_gains(*(values[g] for g in GAIN_NAMES))
        return lambda: self.tracking.set_gains(kp=kp, kd=kd, ki=ki)

    def prepare_switches(self, values, changed):
        """Return the step that sets feedforward and compensation (and subscribes to the
        estimate while it is needed)."""
        feedforward, compensate = bool(values['feedforward']), \
            bool(values['compensate_disturbance'])

        def apply():
            self.tracking.feedforward = feedforward
            self.tracking.compensate = compensate
            self.subscribe_estimates(self.wants_estimates())
        return apply

    def subscribe_estimates(self, on: bool) -> None:
        """Subscribe to the observer's stamped estimate while compensating, else not."""
        if on and self.sub_estimate is None:
            self.sub_estimate = self.create_subscription(  # raw: JointStateMapper.decode
                JointState, self.p['estimate_topic'], self.on_estimate, STATE_QOS, raw=True)
            self.fast_lane.add(self.sub_estimate)
        elif not on and self.sub_estimate is not None:
            self.fast_lane.remove(self.sub_estimate)
            self.destroy_subscription(self.sub_estimate)
            self.sub_estimate = None
            self.estimates.clear()
            self.last_estimate = None

    def waiting_for(self) -> str:
        """Lockstep: what the pending state waits for (``nothing`` when none is pending)."""
        if self.pending is None:
            return 'nothing'
        ns = self.pending[0]
        parts = []
        if self.wants_estimates() and ns not in self.estimates:
            parts.append(f'its estimate on {self.sub_estimate.topic_name} '
                         f'({self.estimates_received} received)')
        if self.sub_flag is not None and not self.flags:
            parts.append(f'its collision flag on {self.sub_flag.topic_name} '
                         f'({self.flags_received} received, '
                         f'{self.sub_flag.get_publisher_count()} publisher(s) seen)')
        return (f"the observer's answer to the state at t = {ns / NS:g} s: "
                + (' and '.join(parts) or 'nothing missing'))

    def check_stall(self) -> None:
        """Lockstep: warn (once per held state) when a state waited :data:`LOCKSTEP_STALL`
        for the observer's estimate or flag (the simulator then waits for this command)."""
        held = time.monotonic() - self.pending_since
        if self.pending is not None and not self.stall_reported and held >= LOCKSTEP_STALL:
            self.stall_reported = True
            self.get_logger().warning(f'lockstep: no command for {held:.1f} s, waiting for '
                                      f'{self.waiting_for()}')

    def publish_diagnostics(self) -> None:
        """Publish the ~1 Hz status."""
        self.check_stall()
        a = self.actions
        failures = a['failed'] + a['timed_out'] + a['unavailable']
        level = ERROR if failures else WARN if self.rejects.total else OK
        message = (f'reaction service: {a["failed"]} failed, {a["timed_out"]} timed out, '
                   f'{a["unavailable"]} unavailable' if failures else 'running')
        self.pub_diag.publish(diagnostics_message(self, level, message, {
            'states_received': self.states, 'commands_published': self.commands,
            'estimates_received': self.estimates_received,
            'flags_received': self.flags_received,
            **({'lockstep_waiting': self.waiting_for()} if self.lockstep else {}),
            **self.readers.diagnostics(),
            'rejected_inputs': self.rejects.total,
            'restarts_detected': self.restarts_detected,
            'compensation': self.tracking.compensate,
            'kp': np.array2string(self.tracking.kp, precision=4),
            **self.reaction_values(),
        }))


def main(args=None) -> int:
    """Entry point of ``ros2 run almega_fto_ros effort_controller``."""
    return run_node(EffortController, args)


if __name__ == '__main__':
    raise SystemExit(main())
