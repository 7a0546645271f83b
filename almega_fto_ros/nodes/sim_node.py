"""``almega_sim``: the simulated Almega 16 (or any URDF arm) on ROS 2.

Publishes ``/joint_states`` (position, velocity, and as effort the torque applied over the
interval that ended at ``header.stamp``), the ground truth ``/almega_sim/true_disturbance``
(JointState, effort only) and, in lockstep, ``/clock``; subscribes
``/effort_controller/commands`` (Float64MultiArray in ``joint_names`` order).

Modes (parameter ``mode``):

- ``realtime``: a wall-clock timer steps the simulator at ``rate_hz`` with the latest command
  held (zero-order hold). A watchdog applies zero torque (or holds the last command) when no
  command arrived for ``watchdog_timeout`` seconds.
- ``lockstep``: the simulator publishes state k, then advances only after the command
  answering it arrived (and, with ``lockstep_wait_observer``, after the observer's estimate for
  state k), so a run is deterministic whatever the load and equals ``simulate``.
"""

import time
from typing import Optional

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from diagnostic_msgs.msg import DiagnosticArray

from ..core import params as P
from ..core.scenario import build_model, build_simulator, initial_state
from ..errors import MessageError
from .common import OK, STATE_QOS, WARN, Rejects, declare_schema, diagnostics_message, qos, \
    run_node
from .conversions import check_command, ns_to_stamp, seconds_to_ns, stamp_to_ns

EXTRA = [
    P.ParamSpec('mode', 'realtime', 'realtime (wall-clock timer) or lockstep (sim time)', True,
                choices=('realtime', 'lockstep')),
    P.ParamSpec('watchdog_timeout', 0.1, 'No command for this long -> watchdog action [s] '
                '(0: off)', minimum=0.0),
    P.ParamSpec('watchdog_action', 'zero', 'zero torque or hold the last command',
                choices=('zero', 'hold')),
    P.ParamSpec('lockstep_wait_observer', True, 'In lockstep, also wait for the observer '
                'estimate of each state before stepping', True),
    P.ParamSpec('wait_subscribers', 2, '/joint_states subscribers to wait for before the '
                'first state (both modes; also waits for a command publisher)', True,
                minimum=0),
    P.ParamSpec('start_settle', 0.5, 'Time every peer must stay matched before the first '
                'state is published [s]', True, minimum=0.0),
    P.ParamSpec('exit_at_end', True, 'In lockstep, exit when duration is reached', True),
    P.ParamSpec('sensor_data_qos', False, 'Publish the state best-effort (sensor data QoS)',
                True),
]


class AlmegaSim(Node):
    """The simulator node; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('almega_sim')
        self.p = declare_schema(self, P.SIM, EXTRA)
        self.sim = build_simulator(self.p, build_model(self.p))
        self.n = self.sim.model.n
        self.names = list(self.sim.model.joint_names)
        self.lockstep = self.p['mode'] == 'lockstep'
        self.rejects = Rejects(self)
        self.pub_state = self.create_publisher(JointState, '/joint_states',
                                               qos(self.p['sensor_data_qos']))
        self.pub_truth = self.create_publisher(JointState, '/almega_sim/true_disturbance',
                                               STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if self.lockstep else None
        self.sub_command = self.create_subscription(
            Float64MultiArray, '/effort_controller/commands', self.on_command, STATE_QOS)
        self.wait_observer = self.lockstep and self.p['lockstep_wait_observer']
        self.sub_estimate = None
        if self.wait_observer:
            self.sub_estimate = self.create_subscription(
                JointState, '/fto_observer/external_joint_torques', self.on_estimate, STATE_QOS)
        self.matched_since: Optional[float] = None
        self.command = np.zeros(self.n)
        self.command_time: Optional[float] = None
        self.command_pending = False
        self.estimate_ns = -1
        self.commands_received = 0
        self.publishers_seen = 0
        self.watchdog_trips = 0
        self.watchdog_active = False
        self.saturated_steps = 0
        self.published = 0
        self.started = False
        self.finished = False
        self.steps_end = (int(round(self.p['duration'] * self.p['rate_hz']))
                          if self.p['duration'] > 0 else None)
        self.sample = self.sim.reset(*initial_state(self.p, self.n))
        self.state_msg = JointState(name=self.names)
        self.truth_msg = JointState(name=self.names)
        period = 1.0 / self.p['rate_hz']
        if self.lockstep:
            self.start_timer = self.create_timer(0.05, self.try_start)
        else:
            self.create_timer(period, self.on_tick)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(
            f"{self.p['mode']} at {self.p['rate_hz']:g} Hz, joints {self.names}, "
            f"disturbances {self.p['disturbances']}")

    # --- inputs ----------------------------------------------------------------------------

    def on_command(self, msg: Float64MultiArray) -> None:
        """Accept a valid command; reject (count, log) a malformed one."""
        try:
            self.command = check_command(msg.data, self.n)
        except MessageError as exc:
            self.rejects('command', str(exc))
            return
        self.commands_received += 1
        self.command_time = time.monotonic()
        self.command_pending = True
        if self.lockstep:
            self.try_advance()

    def on_estimate(self, msg: JointState) -> None:
        """Note the stamp of the observer's latest estimate (lockstep pacing)."""
        self.estimate_ns = stamp_to_ns(msg.header.stamp)
        self.try_advance()

    # --- stepping --------------------------------------------------------------------------

    def publish_sample(self) -> None:
        """Publish the current sample: state, ground truth and (lockstep) clock."""
        s = self.sample
        ns = seconds_to_ns(s.t)
        msg = self.state_msg
        ns_to_stamp(ns, msg.header.stamp)
        msg.position, msg.velocity, msg.effort = s.q.tolist(), s.v.tolist(), s.tau.tolist()
        self.pub_state.publish(msg)
        truth = self.truth_msg
        truth.header.stamp = msg.header.stamp
        truth.effort = s.tau_d.tolist()
        self.pub_truth.publish(truth)
        if self.pub_clock is not None:
            clock = Clock()
            clock.clock = msg.header.stamp
            self.pub_clock.publish(clock)
        self.published += 1

    def step(self, tau) -> None:
        """Advance one control interval with ``tau`` held."""
        self.sample = self.sim.step(tau)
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
                   and (self.sub_estimate is None or self.sub_estimate.get_publisher_count() >= 1))
        if not matched:
            self.matched_since = None
            return False
        if self.matched_since is None:
            self.matched_since = time.monotonic()
        return time.monotonic() - self.matched_since >= self.p['start_settle']

    def try_start(self) -> None:
        """Lockstep: publish the first state once every peer is matched."""
        if self.started or not self.peers_ready():
            return
        self.started = True
        self.start_timer.cancel()
        self.command_pending = False
        self.publish_sample()

    def try_advance(self) -> None:
        """Lockstep: step once the command (and estimate) for the current state arrived."""
        if not self.started or self.finished or not self.command_pending:
            return
        if self.wait_observer and self.estimate_ns < seconds_to_ns(self.sample.t):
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
            self.create_timer(0.3, self._exit)

    def _exit(self) -> None:
        raise SystemExit(0)

    def on_tick(self) -> None:
        """Real time: one step with the latest command (watchdog applied), then publish."""
        if not self.started:
            if self.peers_ready():
                self.started = True
                self.publish_sample()
            return
        timeout = self.p['watchdog_timeout']
        tau = self.command
        stale = (self.command_time is None
                 or (timeout > 0 and time.monotonic() - self.command_time > timeout))
        if stale:
            if self.command_time is not None and not self.watchdog_active:
                self.watchdog_trips += 1
                self.get_logger().warn('command watchdog: no command for '
                                       f'{timeout:g} s, applying {self.p["watchdog_action"]}')
            self.watchdog_active = self.command_time is not None
            if self.p['watchdog_action'] == 'zero' or self.command_time is None:
                tau = np.zeros(self.n)
        else:
            self.watchdog_active = False
        self.step(tau)
        self.publish_sample()

    def publish_diagnostics(self) -> None:
        """Publish the ~1 Hz status."""
        pubs = self.count_publishers('/effort_controller/commands')
        level = OK
        message = 'running'
        if self.watchdog_active:
            level, message = WARN, 'command watchdog active'
        elif pubs > 1:
            level, message = WARN, f'{pubs} publishers on /effort_controller/commands'
        elif self.finished:
            message = 'run complete'
        self.pub_diag.publish(diagnostics_message(self, level, message, {
            'mode': self.p['mode'], 'sim_time': f'{self.sample.t:.3f}',
            'steps': self.sim.k, 'states_published': self.published,
            'commands_received': self.commands_received,
            'command_publishers': pubs, 'rejected_commands': self.rejects.total,
            'watchdog_trips': self.watchdog_trips, 'saturated_steps': self.saturated_steps,
        }))


def main(args=None) -> int:
    """Entry point of ``ros2 run almega_fto_ros almega_sim``."""
    return run_node(AlmegaSim, args)


if __name__ == '__main__':
    raise SystemExit(main())
