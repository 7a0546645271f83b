"""Spinning a node: the stop request of SIGINT/SIGTERM, the fast lane of the per-sample
entities and the :class:`Spinner` that serves it, steady-clock timers, and :func:`run_node`
(the nodes' ``main()``)."""

import inspect
import signal
import sys
import time
from typing import Callable, Dict

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ..errors import AlmegaFtoError


def steady_timer(node: Node, period: float, callback: Callable[[], None]):
    """Create a timer on the steady (wall) clock, whatever ``use_sim_time`` says.

    With ``use_sim_time`` a node's own clock follows ``/clock``, which stands still until the
    simulator publishes; the start handshake, the real-time step, the diagnostics and the
    recorder's discovery must run on wall-clock time or the system would never start.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class _StopRequest:
    """SIGINT/SIGTERM handler that only records the signal; the spin loop checks it.

    rclpy's own handler raises KeyboardInterrupt wherever the main thread is, so a callback
    could be cut half-way (a state published but not counted, its ground truth never sent).
    With this flag the executor finishes the callback it is in and the loop ends between
    callbacks, so the final counters are exact.
    """

    signum: int = 0

    def __call__(self, signum: int, frame) -> None:
        self.signum = signum


#: The process's stop request (one node per process).
STOP = _StopRequest()


#: Longest wait of one executor pass: the stop latency after SIGINT/SIGTERM [s].
SPIN_PERIOD = 0.1
#: While a :class:`FastLane` stream flows, the executor serves the node's other entities
#: (timers, services, other subscriptions) at least this often [s].
FAST_SLICE = 0.01


class FastLane:
    """The per-sample entities of a node (its inputs, its step timer), served without the
    executor by a :class:`Spinner`.

    rclpy's ``SingleThreadedExecutor`` rebuilds its wait set from every entity of the node
    (subscriptions, timers, six parameter services, the reset service, the QoS event handlers
    of every publisher) on each pass: at 1 kHz that bookkeeping costs more than the message
    itself (docs/ROS.md, "Rates and CPU"). Every subscription whose messages come with each sample
    belongs in the lane (one left to the executor would wait up to :data:`FAST_SLICE`).

    Args:
        subscriptions: The subscriptions to take directly.
        timers: The timers to fire directly (the simulator's step).
    """

    def __init__(self, subscriptions: list, timers: list = ()) -> None:
        self.subscriptions: list = []
        #: Per subscription: whether its callback takes ``(message, message_info)``.
        self.with_info: Dict[object, bool] = {}
        self.timers = list(timers)
        for sub in subscriptions:
            self.add(sub)

    def add(self, sub) -> None:
        """Take ``sub`` in the lane from now on."""
        self.subscriptions.append(sub)
        self.with_info[sub] = takes_info(sub.callback)

    def remove(self, sub) -> None:
        """Leave ``sub`` (before destroying it)."""
        self.subscriptions.remove(sub)
        del self.with_info[sub]


def takes_info(callback: Callable) -> bool:
    """Return whether a subscription callback takes ``(message, message_info)``: rclpy's rule
    (a callback callable with one argument gets the message alone)."""
    try:
        inspect.signature(callback).bind(object())
        return False
    except TypeError:
        return True


class Spinner:
    """Spins nodes: their :class:`FastLane` entities from a wait set of their own, everything
    else through the executor.

    One pass waits (up to :data:`FAST_SLICE`) on the lanes' subscriptions and timers only,
    fires the ready timers and takes the waiting messages straight into their callbacks; the
    executor serves the nodes' other entities (timers, services, other subscriptions) every
    :data:`FAST_SLICE` while the lanes are busy, and blocks on everything (``timeout``) when
    they are idle. Messages keep their order per topic (one queue, taken by one thread).
    Without lanes a pass is ``executor.spin_once(timeout)``.

    Args:
        executor: The executor the nodes were added to.
        nodes: The nodes (a node's lane is its ``fast_lane`` attribute, if any).
    """

    def __init__(self, executor, nodes: list) -> None:
        self.executor = executor
        self.lanes = [n.fast_lane for n in nodes if getattr(n, 'fast_lane', None)]
        self._context = nodes[0].context.handle if nodes else None
        self._wait_set = None
        self._size = (0, 0)
        self._served = time.monotonic()

    def _wait(self, timeout: float, subs: list, timers: list) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation
        size = (len(subs), len(timers))
        if self._wait_set is None or size != self._size:
            self._wait_set = rclpy_implementation.WaitSet(size[0], 0, size[1], 0, 0, 0,
                                                          self._context)
            self._size = size
        ws = self._wait_set
        ws.clear_entities()
        for sub in subs:
            ws.add_subscription(sub.handle)
        for timer in timers:
            ws.add_timer(timer.handle)
        ws.wait(int(timeout * 1e9))

    @staticmethod
    def _drain(subs: list, timers: list, limit: int = 100) -> int:
        """Fire the ready timers, then take up to ``limit`` messages in all from ``subs``
        (``(subscription, with_info)`` pairs) into their callbacks; return how many."""
        done = 0
        for timer in timers:
            with timer.handle:
                if not timer.handle.is_timer_ready():
                    continue
                timer.handle.call_timer()
            timer.callback()
            done += 1
        for sub, with_info in subs:
            while done < limit:
                with sub.handle:
                    info = sub.handle.take_message(sub.msg_type, sub.raw)
                if info is None:
                    break
                if with_info:                # a callback of (message, message info)
                    sub.callback(*info)
                else:
                    sub.callback(info[0])
                done += 1
        return done

    def spin_once(self, timeout: float = 0.1) -> None:
        """One pass (see the class docstring); ``timeout`` [s] bounds an idle wait."""
        if not self.lanes:
            self.executor.spin_once(timeout_sec=timeout)
            return
        subs = [(s, lane.with_info[s]) for lane in self.lanes for s in lane.subscriptions]
        timers = [t for lane in self.lanes for t in lane.timers]
        if not subs and not timers:  # an empty lane (the live view while nobody watches)
            self.executor.spin_once(timeout_sec=timeout)
            return
        self._wait(min(timeout, FAST_SLICE), [s for s, _ in subs], timers)
        if not self._drain(subs, timers):  # nothing flows: block on the whole node
            self.executor.spin_once(timeout_sec=timeout)
            self._served = time.monotonic()
        elif time.monotonic() - self._served >= FAST_SLICE:
            self.executor.spin_once(timeout_sec=0.0)
            self._served = time.monotonic()


def run_node(factory: Callable[[], Node], args=None) -> int:
    """Jazzy-style main: init, build the node, spin until SIGINT/SIGTERM, clean up.

    The signals end the spin between callbacks (see :class:`_StopRequest`); the node's
    ``close()`` (if any) then runs while the context is still valid (its last log line reaches
    ``/rosout``), then the node is destroyed. A configuration error (bad parameter, unloadable
    URDF, a params file rcl cannot parse) is printed in one line and gives exit status 2.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:  # e.g. a params file rcl cannot parse
        print(f'[ERROR] cannot initialise ROS (bad --ros-args?): {exc}', file=sys.stderr,
              flush=True)
        return 2
    stop = STOP
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = Spinner(executor, [node])
        while not stop.signum and rclpy.ok():
            spinner.spin_once(SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except AlmegaFtoError as exc:
        print(f'[ERROR] {exc}', file=sys.stderr, flush=True)
        code = 2
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
