"""``almega_sim``: the simulated Almega 16 (or any URDF arm) on ROS 2.

Publishes ``joint_states`` (relative names: ``/joint_states`` in the root namespace;
position, velocity, and as effort the torque applied over the interval that ended at
``header.stamp``, as the ``effort_sensor.*`` model reports it; stamps with the
``timing.stamp_jitter`` error), the ground truth ``~/true_disturbance`` (JointState, effort
only), with a contact body (``contact.enabled``) its ground truth ``~/contact_wrench``
(geometry_msgs/WrenchStamped: the force the body exerts on the arm, base axes, about the
contact point), ``~/contact_point`` (geometry_msgs/PointStamped: the arm's contact point, base
frame) and ``~/contact_penetration`` (geometry_msgs/Vector3Stamped: the penetration vector
max(delta, 0) u along the body's outward normal u, its norm the penetration [m]), all stamped as
the state, in lockstep ``/clock``, and once its nominal model's URDF on ``robot_description``
(std_msgs/String, transient-local, as a robot's robot_state_publisher does: the controller and
the observer started without a model take it from there); subscribes ``command_topic``
(``effort_controller/commands``, Float64MultiArray in ``joint_names`` order). Its timers run
on the wall clock whatever ``use_sim_time`` says (``executor.steady_timer``).

Modes (parameter ``mode``):

- ``realtime``: a wall-clock timer steps the simulator at ``rate_hz`` with the latest command
  held (zero-order hold); the first step waits for the first command (the arm is held at its
  initial state until its controller answers). A watchdog applies zero torque (or holds the
  last command) when no command arrived for ``watchdog_timeout`` seconds of wall-clock time
  *and* for as many periods of steps: a stall of the simulator itself (its commands are still
  queued, unread, when its late tick runs) is not taken for a dead controller.
- ``lockstep``: the first state waits, besides the peers below, until each output named in
  ``lockstep_readers`` (``true_disturbance``, ``clock``, ``contact_*``: those the recorder and
  bringup's own view take, set by bringup) has matched its readers
  (:mod:`almega_fto_ros.nodes.lockstep`). The simulator publishes state k, then advances only
  after the command answering it arrived (and, with ``lockstep_wait_observer``, after the
  observer's estimate for state k), so a run is deterministic whatever the load and equals
  ``simulate``. A consumer that must see every message without being waited for each step
  (the recorder, a test client) publishes its progress, the number of states it received
  (std_msgs/UInt64), on a topic named in ``lockstep_gates``: the simulator then never runs
  more than ``lockstep_window`` states ahead of it, so no writer history (keep-last 100) can
  wrap before that consumer took its messages, whatever the load (the consumer must report at
  least every ``lockstep_window`` states).

Diagnostics (``/diagnostics``, 1 Hz) count what a supervisor needs: ``states_published``,
``commands_received``, ``command_publishers`` (WARN when more than one node commands the
arm), ``rejected_commands``, ``watchdog_trips`` (WARN while the watchdog is active, and once
after a trip shorter than the report period), ``saturated_steps`` (steps in which a command
beyond the URDF effort limit was clipped), ``start_republished`` and, in real time, the
deadline figures of :class:`~almega_fto_ros.nodes.diagnostics.TickMonitor`
(``overruns``: ticks that started more than one period late, ``missed_periods``,
``max_lateness_ms``, ``wall_rate_hz``). At shutdown the node logs the same counters once
(``final counts: states_published=N ...``), so that a supervisor can compare them with what
was received or recorded.

Run-time parameter changes: ``watchdog_timeout`` and ``watchdog_action`` apply from the next
step (validated as at start: a refused value names the parameter, the value and what was
expected); the plant's friction and ``duration`` define the run and are refused with a reason
(restart the simulator to change them), as every structural parameter is.

Service ``~/start`` (std_srvs/Trigger): with ``start_paused``, the first state waits for this
call as well as for the peers (a tool or test that must see the run from its first message
calls it once its own subscriptions are matched), and ``start_settle`` counts from the call
too unless ``start_settle_from_call`` is false (then from the peers' match only: ``bringup``'s
release, which comes once the graph shows the recorder's subscriptions); without
``start_paused`` the call only reports that the simulator is not paused.

A (re)started simulator always starts from the initial state (``initial_position``,
``initial_velocity``) at t = 0: after a restart the stamps go backwards and consumers start a
new session (the observer and the controller reset).
"""

import time
from typing import Optional

import numpy as np
from rclpy.node import Node
from geometry_msgs.msg import Point, PointStamped, Vector3, Vector3Stamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String, UInt64
from std_srvs.srv import Trigger
from diagnostic_msgs.msg import DiagnosticArray

from ..core import params as P
from ..core.scenario import build_model, build_plant, build_simulator, initial_state
from ..errors import MessageError
from .conversions import check_command_cdr, ns_to_stamp, seconds_to_ns, stamp_to_ns
from .diagnostics import OK, WARN, Rejects, TickMonitor, diagnostics_message
from .executor import FastLane, run_node, steady_timer
from .lockstep import LOCKSTEP_STALL, LockstepReaders
from .parameters import RuntimeParameters, declare_schema
from .qos import DESCRIPTION_QOS, DESCRIPTION_TOPIC, STATE_QOS, qos
from .raw_messages import RawStamped, raw_wrench

#: Real time: while no command answered the first state, the initial state is published again
#: this often [s] (the arm is held until the first command).
START_REPUBLISH = 0.5


class AlmegaSim(Node):
    """The simulator node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('almega_sim', **kwargs)
        self.p = declare_schema(self, P.SIM)
        self.runtime = RuntimeParameters(self, P.SIM, self.p)
        self.runtime.rule(RUNTIME_PARAMS, self.prepare_watchdog)
        self.sim = build_simulator(self.p, build_plant(self.p))
        if self.p['publish_robot_description']:
            # The catalogue model (the nominal one), never the plant's perturbed inertias.
            self.pub_description = self.create_publisher(String, DESCRIPTION_TOPIC,
                                                         DESCRIPTION_QOS)
            self.pub_description.publish(String(data=build_model(self.p).urdf_xml))
        if self.p['timing.drop_probability'] > 0:
            self.get_logger().warn('timing.drop_probability applies to offline runs (simulate '
                                   'and the bags it writes); this node publishes every state '
                                   '(with the stamp jitter of timing.stamp_jitter)')
        self.n = self.sim.model.n
        self.names = list(self.sim.model.joint_names)
        self.lockstep = self.p['mode'] == 'lockstep'
        self.rejects = Rejects(self)
        self.pub_state = self.create_publisher(JointState, 'joint_states',
                                               qos(self.p['sensor_data_qos']))
        self.pub_truth = self.create_publisher(JointState, '~/true_disturbance',
                                               STATE_QOS)
        self.pub_contact = None
        if self.sim.contact is not None:
            self.pub_contact = (
                self.create_publisher(WrenchStamped, '~/contact_wrench', STATE_QOS),
                self.create_publisher(PointStamped, '~/contact_point', STATE_QOS),
                self.create_publisher(Vector3Stamped, '~/contact_penetration', STATE_QOS))
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if self.lockstep else None
        outputs = {'true_disturbance': self.pub_truth, 'clock': self.pub_clock,
                   **dict(zip(('contact_wrench', 'contact_point', 'contact_penetration'),
                              self.pub_contact or ()))}
        self.readers = LockstepReaders.from_params(
            self, {k: pub for k, pub in outputs.items() if pub is not None}, self.p)
        self.sub_command = self.create_subscription(  # raw: conversions.check_command_cdr
            Float64MultiArray, self.p['command_topic'], self.on_command, STATE_QOS, raw=True)
        self.wait_observer = self.lockstep and self.p['lockstep_wait_observer']
        self.sub_estimate = None
        if self.wait_observer:
            self.sub_estimate = self.create_subscription(
                JointState, self.p['estimate_topic'], self.on_estimate, STATE_QOS)
        self.gates = {}
        self.gate_progress = {}
        if self.lockstep:
            for topic in (t for t in self.p['lockstep_gates'] if t):
                self.gate_progress[topic] = 0
                self.gates[topic] = self.create_subscription(
                    UInt64, topic, lambda msg, t=topic: self.on_gate(t, msg), STATE_QOS)
        self.gate_waits = 0
        self.matched_since: Optional[float] = None
        self.start_requested = not self.p['start_paused']
        self.create_service(Trigger, '~/start', self.on_start)
        self.command = np.zeros(self.n)
        self.command_time: Optional[float] = None
        self.command_pending = False
        self.estimate_ns = -1
        self.commands_received = 0
        self.publishers_seen = 0
        self.watchdog_trips = 0
        self.watchdog_active = False
        self.watchdog_since = 0.0
        self.watchdog_reported = True  # every trip is reported by one WARN status at least
        self.steps_since_command = 0
        self.held_since = 0.0
        self.start_republished = 0
        self.watchdog_steps = watchdog_steps(self.p)
        self.saturated_steps = 0
        self.published = 0
        self.started = False
        self.finished = False
        self.last_step_wall = time.monotonic()
        self.stall_reported = False
        self.steps_end = (int(round(self.p['duration'] * self.p['rate_hz']))
                          if self.p['duration'] > 0 else None)
        self.sample = self.sim.reset(*initial_state(self.p, self.n))
        # published as CDR bytes (raw_messages.RawStamped)
        self.raw_state = RawStamped(lambda p, v, e: JointState(
            name=self.names, position=p, velocity=v, effort=e), self.n, blocks=3)
        self.raw_truth = RawStamped(lambda e: JointState(name=self.names, effort=e), self.n)
        if self.pub_contact is not None:
            frame = self.p['base_frame']
            self.raw_contact = (  # the contact's ground truth: wrench (a force), point, depth
                raw_wrench(frame),
                RawStamped(lambda x: PointStamped(header=Header(frame_id=frame),
                                                  point=Point(x=x[0], y=x[1], z=x[2])), 3),
                RawStamped(lambda x: Vector3Stamped(header=Header(frame_id=frame),
                                                    vector=Vector3(x=x[0], y=x[1], z=x[2])),
                           3))
        period = 1.0 / self.p['rate_hz']
        self.ticks = TickMonitor(period)
        lane = [self.sub_command] + ([self.sub_estimate] if self.sub_estimate else []) + list(
            self.gates.values())
        if self.lockstep:
            self.start_timer = steady_timer(self, 0.05, self.try_start)
            self.fast_lane = FastLane(lane)
        else:
            self.fast_lane = FastLane(lane, [steady_timer(self, period, self.on_tick)])
        steady_timer(self, 1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"{self.p['mode']} at {self.p['rate_hz']:g} Hz, joints {self.names}, "
            f"disturbances {self.p['disturbances']}; plant: "
            f"{'compiled (C++)' if self.sim.compiled else 'Python reference'}")

    # --- inputs ----------------------------------------------------------------------------

    def on_command(self, data: bytes) -> None:
        """Accept a valid command (its CDR bytes); reject (count, log) a malformed one."""
        try:
            self.command = check_command_cdr(data, self.n)
        except MessageError as exc:
            self.rejects('command', str(exc), key=exc.kind)
            return
        self.commands_received += 1
        if self.command_time is None and self.started and not self.lockstep:
            self.get_logger().info('first command, '
                                   f'{time.monotonic() - self.held_since:.3f} s after the first '
                                   'state: stepping')
        self.command_time = time.monotonic()
        self.steps_since_command = 0
        self.command_pending = True
        if self.lockstep:
            self.try_advance()

    def on_gate(self, topic: str, msg: UInt64) -> None:
        """Note a gated consumer's progress (states received); lockstep pacing."""
        self.gate_progress[topic] = max(self.gate_progress[topic], int(msg.data))
        self.try_advance()

    def on_estimate(self, msg: JointState) -> None:
        """Note the stamp of the observer's latest estimate (lockstep pacing)."""
        self.estimate_ns = stamp_to_ns(msg.header.stamp)
        self.try_advance()

    # --- stepping --------------------------------------------------------------------------

    def publish_sample(self) -> None:
        """Publish the current sample: state, ground truth and (lockstep) clock."""
        s = self.sample
        ns = seconds_to_ns(s.stamp)
        self.pub_state.publish(self.raw_state(s.q.tolist(), s.v.tolist(), s.effort.tolist(),
                                              ns=ns))
        self.pub_truth.publish(self.raw_truth(s.tau_d.tolist(), ns=ns))
        if self.pub_contact is not None:
            self.publish_contact(ns)
        if self.pub_clock is not None:
            clock = Clock()
            ns_to_stamp(ns, clock.clock)
            self.pub_clock.publish(clock)
        self.published += 1

    def publish_contact(self, ns: int) -> None:
        """Publish the contact's ground truth of the current sample, stamped ``ns`` [ns], as
        CDR bytes like the state (three messages with every state)."""
        c = self.sample.contact
        values = (c.force.tolist() + [0.0, 0.0, 0.0], c.point.tolist(),
                  self.sim.contact.penetration_vector(c).tolist())
        for pub, raw, block in zip(self.pub_contact, self.raw_contact, values):
            pub.publish(raw(block, ns=ns))

    def step(self, tau) -> None:
        """Advance one control interval with ``tau`` held."""
        self.sample = self.sim.step(tau)
        self.last_step_wall, self.stall_reported = time.monotonic(), False
        if self.sample.saturated.any():
            self.saturated_steps += 1

    def peers_ready(self) -> bool:
        """Return whether every peer has been matched for ``start_settle`` seconds.

        A reliable, volatile message published before both ends of a match exist is lost; in
        lockstep a lost message stalls the run, in real time the first states would have no
        estimate. So the first state waits for ``wait_subscribers`` subscribers of
        ``/joint_states``, a command publisher and (lockstep) the observer's estimate
        publisher, then a settle time that lets the other side of each match complete too.
        """
        matched = (self.pub_state.get_subscription_count() >= self.p['wait_subscribers']
                   and self.sub_command.get_publisher_count() >= 1
                   and (self.sub_estimate is None or self.sub_estimate.get_publisher_count() >= 1)
                   and all(g.get_publisher_count() >= 1 for g in self.gates.values()))
        if not matched:
            self.matched_since = None
            return False
        if self.matched_since is None:
            self.matched_since = time.monotonic()
        return (self.start_requested
                and time.monotonic() - self.matched_since >= self.p['start_settle'])

    def on_start(self, request, response):
        """``~/start``: release a ``start_paused`` simulator (it starts once its peers are)."""
        if self.started:
            response.success, response.message = False, 'already started'
        elif self.start_requested:
            response.success = True
            response.message = 'not paused: starting once every peer is matched'
        else:
            self.start_requested = True
            if self.p['start_settle_from_call']:
                self.matched_since = None   # start_settle counts from the call too
            response.success, response.message = True, 'starting once every peer is matched'
            self.get_logger().info('~/start called: starting once every peer is matched')
        return response

    def try_start(self) -> None:
        """Lockstep: publish the first state once every peer is matched."""
        if self.started or not self.peers_ready():
            return
        self.started = True
        self.last_step_wall = time.monotonic()
        self.start_timer.cancel()
        self.command_pending = False
        self.readers.wait()   # the outputs besides /joint_states (wait_subscribers)
        self.log_start()
        self.publish_sample()

    def log_start(self) -> None:
        """Log the start of the data flow (first state) with the matched peers."""
        self.get_logger().info(
            f'first state published: {self.pub_state.get_subscription_count()} /joint_states '
            f'subscriber(s), {self.sub_command.get_publisher_count()} command publisher(s); '
            f'initial state at t = {self.sample.t:g} s')

    def try_advance(self) -> None:
        """Lockstep: step once the command (and estimate) for the current state arrived."""
        if not self.started or self.finished or not self.command_pending:
            return
        if self.wait_observer and self.estimate_ns < seconds_to_ns(self.sample.stamp):
            return
        if self.gates and (self.published - min(self.gate_progress.values())
                           >= self.p['lockstep_window']):
            self.gate_waits += 1
            return
        if self.steps_end is not None and self.sim.k >= self.steps_end:
            self.finish()
            return
        self.command_pending = False
        self.step(self.command)
        self.publish_sample()

    def finish(self) -> None:
        """Lockstep: the run reached its duration."""
        self.finished = True
        self.get_logger().info(f'run complete: {self.sim.k} steps, t = {self.sample.t:g} s')
        if self.p['exit_at_end']:
            steady_timer(self, 0.3, self._exit)

    def _exit(self) -> None:
        raise SystemExit(0)

    def on_tick(self) -> None:
        """Real time: one step with the latest command (watchdog applied), then publish.

        Until the first command answers the first state, the arm is held at its initial state
        (no step: like a robot whose brakes open when its controller is active), so that a
        late first command (a restarted simulator, a busy machine) never lets it fall under
        zero torque first. The initial state is published again every
        :data:`START_REPUBLISH` seconds meanwhile, in case the first one was lost.
        """
        if not self.started:
            if self.peers_ready():
                self.started = True
                self.ticks.tick()
                self.log_start()
                self.publish_sample()
                self.held_since = time.monotonic()
            return
        self.ticks.tick()
        if self.command_time is None:
            waited = time.monotonic() - self.held_since
            if waited >= START_REPUBLISH * (self.start_republished + 1):
                self.start_republished += 1
                self.get_logger().warn(f'no command {waited:.2f} s after the first state: '
                                       'publishing the initial state again')
                self.publish_sample()
            return
        timeout = self.p['watchdog_timeout']
        tau = self.command
        self.steps_since_command += 1
        stale = (timeout > 0 and time.monotonic() - self.command_time > timeout
                 and self.steps_since_command > self.watchdog_steps)
        if stale:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_trips += 1
                self.watchdog_reported = False
                self.watchdog_since = time.monotonic()
                self.get_logger().warn('command watchdog: no command for '
                                       f'{timeout:g} s, applying {self.p["watchdog_action"]}')
            if self.p['watchdog_action'] == 'zero':
                tau = np.zeros(self.n)
        elif self.watchdog_active:
            self.watchdog_active = False
            self.get_logger().info('command watchdog cleared: commands again after '
                                   f'{time.monotonic() - self.watchdog_since:.3f} s')
        self.step(tau)
        self.publish_sample()

    def counters(self) -> dict:
        """Return the run's counters (diagnostics values and the final log line)."""
        values = {
            'steps': self.sim.k, 'states_published': self.published,
            'commands_received': self.commands_received,
            'rejected_commands': self.rejects.total,
            'watchdog_trips': self.watchdog_trips, 'saturated_steps': self.saturated_steps,
        }
        if self.gates:
            values['gate_waits'] = self.gate_waits
        values.update(self.readers.diagnostics())
        if not self.lockstep:
            values['start_republished'] = self.start_republished
            ticks = self.ticks
            values.update({
                'ticks': ticks.ticks, 'overruns': ticks.overruns,
                'overrun_rate': f'{ticks.overrun_rate:.4f}',
                'missed_periods': ticks.missed_periods,
                'max_lateness_ms': f'{ticks.max_lateness * 1e3:.2f}',
                'wall_rate_hz': f'{ticks.wall_rate():.1f}',
            })
        return values

    def close(self) -> None:
        """Log the final counters once (called by ``run_node`` at shutdown)."""
        text = ' '.join(f'{k}={v}' for k, v in self.counters().items())
        self.get_logger().info(f'final counts: {text}')

    def prepare_watchdog(self, values, changed):
        """Return the step that applies a new ``watchdog_timeout`` or ``watchdog_action``
        (both checked by the schema) from the next step."""
        steps = watchdog_steps(values)

        def apply():
            self.watchdog_steps = steps
        return apply

    def waiting_for(self) -> str:
        """Lockstep: what the current state waits for before the next step."""
        if not self.started:
            return 'its peers (start handshake)'
        if not self.command_pending:
            return (f'the command answering the state at t = {self.sample.t:g} s '
                    f'({self.commands_received} commands received)')
        if self.wait_observer and self.estimate_ns < seconds_to_ns(self.sample.stamp):
            last = (f'last estimate t = {self.estimate_ns / 1e9:g} s' if self.estimate_ns >= 0
                    else 'no estimate yet')
            return f'the estimate of the state at t = {self.sample.t:g} s ({last})'
        return ', '.join(f'{t}: {n} of {self.published} states'
                         for t, n in self.gate_progress.items()) or 'nothing'

    def check_stall(self) -> None:
        """Lockstep: warn (once per stall) when no step came for :data:`LOCKSTEP_STALL`."""
        if not self.lockstep or self.finished or not self.started:
            return
        stalled = time.monotonic() - self.last_step_wall
        if stalled >= LOCKSTEP_STALL and not self.stall_reported:
            self.stall_reported = True
            self.get_logger().warning(f'lockstep: no step for {stalled:.1f} s, waiting for '
                                      f'{self.waiting_for()}')

    def publish_diagnostics(self) -> None:
        """Publish the ~1 Hz status."""
        self.check_stall()
        pubs = self.count_publishers(self.sub_command.topic_name)
        level = OK
        message = 'running'
        if self.watchdog_active:
            level, message = WARN, 'command watchdog active'
        elif not self.watchdog_reported:  # a trip shorter than one report period
            level, message = WARN, 'command watchdog tripped since the last report'
        elif pubs > 1:
            level, message = WARN, f'{pubs} publishers on /effort_controller/commands'
        elif self.finished:
            message = 'run complete'
        self.pub_diag.publish(diagnostics_message(self, level, message, {
            'mode': self.p['mode'], 'sim_time': f'{self.sample.t:.3f}',
            'command_publishers': pubs, 'watchdog_active': self.watchdog_active,
            **self.counters(),
        }))
        self.watchdog_reported = True


#: The parameters a running simulator takes (``ros2 param set /almega_sim NAME VALUE``).
RUNTIME_PARAMS = ('watchdog_timeout', 'watchdog_action')


def watchdog_steps(p: dict) -> int:
    """Return the periods of steps without a command that the watchdog also waits for (at
    least one), from ``watchdog_timeout`` [s] and ``rate_hz`` [Hz]."""
    return max(1, int(np.ceil(p['watchdog_timeout'] * p['rate_hz'] - 1e-9)))


def main(args=None) -> int:
    """Entry point of ``ros2 run almega_fto_ros almega_sim``."""
    return run_node(AlmegaSim, args)


if __name__ == '__main__':
    raise SystemExit(main())
