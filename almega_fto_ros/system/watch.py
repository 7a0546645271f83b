"""What ``bringup`` sees of its system on the ROS graph: the recorder's readiness, the states.

:class:`Watch` is bringup's one rclpy node (``bringup_watch``, its own context, spun in a
thread). It tells:

- whether the recorder is ready (:meth:`Watch.recorder_missing`): the graph shows a
  subscription of the node ``mcap_recorder`` (in the system's namespace; on this host or,
  with ``--peer-recorder``, on the other) on every topic bringup waits for, what the recorder
  offers on the graph, never the wording of its log;
- the simulator's topics (:meth:`Watch.sim_topics`), once its ``~/start`` service is on the
  graph (it is created after every publisher of the node), and the release of a simulator
  that bringup started paused (:meth:`Watch.release_sim`, a call of ``~/start``);
- the states (``almega_sim/true_disturbance``, published with every state, reliable): when
  the first one arrived and how much simulated time they cover (:meth:`Watch.covered`,
  summed over the simulator's sessions when a restarted one starts again at t = 0), which a
  real-time ``--duration`` counts;
- with the status line, the figures of :meth:`Watch.line` (state and estimate rates, RMS
  estimation error against the truth of the same stamp, collision).

It never subscribes to ``/joint_states``: the simulator's first state waits for
``wait_subscribers`` subscribers there, which must be the system's own.
"""

import threading
import time
from typing import Dict, Iterable, List, Optional

from ..core import params as P
from ..errors import MessageError
from ..nodes.conversions import cdr_stamp_ns

#: The recorder's node name.
RECORDER_NODE = 'mcap_recorder'
#: A call of the simulator's ``~/start`` unanswered this long is made again [s].
CALL_RETRY = 1.0


def recorder_missing(node, topics: Iterable[str], namespace: str = '') -> List[str]:
    """Return the ``topics`` on which the graph (as ``node`` sees it) shows no subscription of
    the recorder node in ``namespace`` (sorted).

    Args:
        node: An rclpy node (its graph view).
        topics: Fully qualified topic names.
        namespace: The system's namespace ('' for the root).
    """
    ns = namespace or '/'
    missing = []
    for topic in topics:
        subs = node.get_subscriptions_info_by_topic(topic)
        if not any(s.node_name == RECORDER_NODE and s.node_namespace == ns for s in subs):
            missing.append(topic)
    return sorted(missing)


class Watch:
    """bringup's view of the graph and of the states; see the module docstring.

    Args:
        namespace: The system's namespace ('' for the root).
        status: Also follow the estimates and the collision flag (the status line).
    """

    def __init__(self, namespace: str = '', status: bool = True) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from std_srvs.srv import Trigger

        from ..nodes.executor import FastLane
        from ..nodes.qos import STATE_QOS
        self.rclpy = rclpy
        self.namespace = namespace
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('bringup_watch', namespace=namespace or '/',
                                      context=self.context)
        self.lock = threading.Lock()
        self.truth: Dict[int, list] = {}
        self.sq_err = 0.0
        self.count_err = 0
        self.states = 0
        self.estimates = 0
        self.states_total = 0
        self.sim_time = 0.0
        self.collision = False
        #: Monotonic time [s] of the first state's arrival (None before it).
        self.first_state: Optional[float] = None
        self._covered_ns = 0
        self._last_ns: Optional[int] = None
        # Without the status line only the stamps count: taken as CDR bytes, never decoded
        subs = [self.node.create_subscription(
            JointState, 'almega_sim/true_disturbance',
            self.on_truth if status else self.on_truth_bytes, STATE_QOS, raw=not status)]
        if status:
            subs += [self.node.create_subscription(
                JointState, 'fto_observer/external_joint_torques', self.on_estimate,
                STATE_QOS),
                self.node.create_subscription(Bool, 'fto_observer/collision',
                                              self.on_collision, STATE_QOS)]
        # The per-state subscriptions in a fast lane, as the nodes have them: rclpy's executor
        # rebuilds its wait set on each pass, which took bringup 0.3 core at 1 kHz
        self.node.fast_lane = FastLane(subs)
        self._start = self.node.create_client(Trigger, f'{P.SIM}/start')
        self._call = None
        self._called = 0.0
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from ..nodes.executor import SPIN_PERIOD, Spinner
        spinner = Spinner(self.executor, [self.node])
        try:
            while not self._stop.is_set() and self.context.ok():
                spinner.spin_once(SPIN_PERIOD)
        except Exception:  # noqa: BLE001  (shutdown races end the thread quietly)
            pass

    # -- the graph ---------------------------------------------------------------------------

    def recorder_missing(self, topics: Iterable[str]) -> List[str]:
        """Return the (fully qualified) topics that the graph shows no recorder subscription
        on (:func:`recorder_missing`)."""
        return recorder_missing(self.node, topics, self.namespace)

    def sim_ready(self) -> bool:
        """Return whether the simulator's ``~/start`` service is on the graph (the simulator
        creates it after all its publishers)."""
        return self._start.service_is_ready()

    def sim_topics(self) -> Optional[List[str]]:
        """Return the (fully qualified) topics the simulator publishes, as the graph shows
        them; None while the graph does not know the simulator node yet (its endpoints can
        come before the node's name)."""
        ns = self.namespace or '/'
        if (P.SIM, ns) not in self.node.get_node_names_and_namespaces():
            return None
        try:
            found = self.node.get_publisher_names_and_types_by_node(P.SIM, ns)
        except Exception:  # noqa: BLE001  (rclpy: the node is gone again, or not known yet)
            return None
        return sorted(topic for topic, _ in found)

    def release_sim(self) -> Optional[bool]:
        """Call the simulator's ``~/start``; poll again until it answers.

        A call unanswered for :data:`CALL_RETRY` is dropped and made again: after a restart
        the graph can still show the dead simulator's service, whose requests nobody takes.

        Returns:
            None while the call is pending (or the service not there yet); then whether the
            simulator took it (``already started`` counts: an earlier call reached it).
        """
        if self._call is not None and not self._call.done() and \
                time.monotonic() - self._called > CALL_RETRY:
            self._start.remove_pending_request(self._call)
            self._call = None
        if self._call is None:
            if not self._start.service_is_ready():
                return None
            from std_srvs.srv import Trigger
            self._call, self._called = self._start.call_async(Trigger.Request()), \
                time.monotonic()
            return None
        if not self._call.done():
            return None
        result, self._call = self._call.result(), None
        return bool(result is not None and (result.success
                                            or result.message == 'already started'))

    # -- the states --------------------------------------------------------------------------

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_truth_bytes(self, data: bytes) -> None:
        """One state as CDR bytes (no status line): its arrival and the time covered."""
        try:
            ns = cdr_stamp_ns(data)
        except MessageError:  # not the simulator's (it publishes whole messages): not a state
            return
        self._state(ns)

    def on_truth(self, msg) -> None:
        """One state: its arrival, the simulated time covered, the truth by stamp."""
        self._state(self._ns(msg), list(msg.effort))

    def _state(self, ns: int, truth: Optional[list] = None) -> None:
        """Count the state stamped ``ns`` [ns]; keep its ``truth`` (the status line's)."""
        with self.lock:
            if self.first_state is None:
                self.first_state = time.monotonic()
            if self._last_ns is not None and ns > self._last_ns:
                self._covered_ns += ns - self._last_ns
            if self._last_ns is not None and ns < self._last_ns - 500_000_000:
                self.truth.clear()   # stamps went back: a restarted simulator's session
            self._last_ns = ns
            self.states += 1
            self.states_total += 1
            self.sim_time = ns / 1e9
            if truth is None:
                return
            self.truth[ns] = truth
            if len(self.truth) > 5000:
                for k in sorted(self.truth)[:2500]:
                    del self.truth[k]

    def covered(self) -> float:
        """Return the simulated time the states received so far cover [s] (0 before the
        second state; a restarted simulator's session adds its own)."""
        with self.lock:
            return self._covered_ns / 1e9

    def on_estimate(self, msg) -> None:
        """Accumulate the squared error of the estimate against the truth of its stamp."""
        with self.lock:
            self.estimates += 1
            truth = self.truth.pop(self._ns(msg), None)
            if truth is not None and len(truth) == len(msg.effort):
                self.sq_err += sum((a - b) ** 2 for a, b in zip(msg.effort, truth)) / len(truth)
                self.count_err += 1

    def on_collision(self, msg) -> None:
        """Track the collision flag."""
        self.collision = msg.data

    def line(self, dt: float) -> str:
        """Return the status line for the last ``dt`` seconds and reset the counters."""
        with self.lock:
            rms = (self.sq_err / self.count_err) ** 0.5 if self.count_err else float('nan')
            text = (f'[bringup] sim t={self.sim_time:8.3f} s  states {self.states / dt:7.1f}/s  '
                    f'estimates {self.estimates / dt:7.1f}/s  rms err {rms:.4g} N·m  '
                    f'collision {"YES" if self.collision else "no"}')
            self.states = self.estimates = self.count_err = 0
            self.sq_err = 0.0
        return text

    def close(self) -> None:
        """Stop spinning, wait for the spin thread, then destroy the client, the node and the
        context (in that order: a thread still spinning in rcl at exit aborts the process)."""
        self._stop.set()
        self.thread.join(timeout=5.0)
        if self.thread.is_alive():
            # still in rcl (a machine too busy to let it finish its pass): destroying its node
            # and context under it would crash bringup; the process ends soon and frees them
            return
        self.executor.shutdown(timeout_sec=2.0)
        if self._call is not None and not self._call.done():
            self._start.remove_pending_request(self._call)
        self.node.destroy_client(self._start)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


__all__ = ['CALL_RETRY', 'RECORDER_NODE', 'Watch', 'recorder_missing']
