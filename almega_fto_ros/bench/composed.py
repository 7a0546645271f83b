"""``composed``: several nodes in one process on one ``SingleThreadedExecutor`` (composition).

ROS 2 users know this as a component container: the simulator, the controller and the
observer are node classes, so they can share one process instead of three. On this machine
that removes most of the per-process cost of rclpy (one executor, one wait set, one DDS
participant; see docs/BENCHMARKS.md for the measurement). Every node reads its parameters from
the global ``--ros-args`` arguments, so the merged params file that ``bringup`` writes (one
``<node>: ros__parameters:`` section per node) configures all of them at once::

    python -m almega_fto_ros.bench.composed --ros-args --params-file params.yaml
    python -m almega_fto_ros.bench.composed --nodes sim,controller,observer,recorder \\
        --ros-args --params-file params.yaml
    python -m almega_fto_ros.bench.composed --nodes floor_sim,floor_relay,floor_observer

Nodes (``--nodes``, comma-separated, constructed in that order; default
``sim,controller,observer``): ``sim`` (:class:`~almega_fto_ros.nodes.sim_node.AlmegaSim`),
``controller`` (:class:`~almega_fto_ros.nodes.controller_node.EffortController`),
``observer`` (:class:`~almega_fto_ros.nodes.observer_node.FtoObserver`), ``recorder``
(:class:`~almega_fto_ros.nodes.recorder_node.McapRecorder`), and the benchmark's
``floor_sim``, ``floor_relay``, ``floor_observer``, ``floor_recorder``, ``bench_relay``
(:mod:`almega_fto_ros.bench.floor_nodes`).

Signals (handled between callbacks, never inside one):

- SIGINT / SIGTERM: stop. Every node that has ``publish_diagnostics`` publishes its status
  once more (so the final counters are on ``/diagnostics``), the executor spins
  :data:`FINAL_SPIN` seconds to deliver it, the recorder finishes its bag and prints its
  per-topic counts (as ``mcap_recorder`` does), the nodes are destroyed; exit status 0.
- SIGUSR1: quiesce. Every timer of every node is cancelled (the simulator stops stepping, the
  periodic diagnostics stop) while the subscriptions keep being served, so the messages in
  flight are processed. The benchmark uses it to drain the pipeline before reading exact
  counters.
- SIGUSR2: report. Every node that has ``publish_diagnostics`` publishes its status now (the
  benchmark asks for the final counters this way while every process is still running, so
  that no message is lost to a process exiting; it repeats the request if one is missing).

In lockstep the simulator ends the run by raising ``SystemExit`` from a timer; the container
then stops as above with the simulator's exit status. A configuration error (bad parameter,
unloadable URDF) is printed with the node's name and gives exit status 2.

Profiling: with ``ALMEGA_BENCH_PROFILE=FILE`` in the environment the spin loop runs under
``cProfile`` (timer: the CPU time of the executor thread, so waiting is not counted) and the
statistics are written to FILE (``pstats`` format) on exit; py-spy is not available here, and
this profiles every node of the process without touching their code.
"""

import argparse
import cProfile
import importlib
import os
import signal
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from ..errors import AlmegaFtoError
from ..nodes.executor import Spinner

#: Node classes the container can load: short name -> ``module:Class``.
NODE_CLASSES: Dict[str, str] = {
    'sim': 'almega_fto_ros.nodes.sim_node:AlmegaSim',
    'controller': 'almega_fto_ros.nodes.controller_node:EffortController',
    'observer': 'almega_fto_ros.nodes.observer_node:FtoObserver',
    'recorder': 'almega_fto_ros.nodes.recorder_node:McapRecorder',
    'floor_sim': 'almega_fto_ros.bench.floor_nodes:FloorSim',
    'floor_relay': 'almega_fto_ros.bench.floor_nodes:FloorRelay',
    'floor_observer': 'almega_fto_ros.bench.floor_nodes:FloorObserver',
    'floor_recorder': 'almega_fto_ros.bench.floor_nodes:FloorRecorder',
    'bench_relay': 'almega_fto_ros.bench.floor_nodes:BenchRelay',
}
DEFAULT_NODES = ('sim', 'controller', 'observer')
#: Time the executor keeps spinning after the final diagnostics [s] (reliable delivery).
FINAL_SPIN = 0.5
#: ``spin_once`` timeout [s]: how late a signal can be noticed when nothing else happens.
SPIN_TIMEOUT = 0.1
#: Environment variable naming the cProfile output file (unset: no profiling).
PROFILE_ENV = 'ALMEGA_BENCH_PROFILE'


def node_factory(name: str) -> Callable[[], Node]:
    """Return the class of node ``name`` (see :data:`NODE_CLASSES`).

    Raises:
        ValueError: ``name`` is not a known node.
    """
    try:
        module, cls = NODE_CLASSES[name].split(':')
    except KeyError:
        raise ValueError(f'unknown node {name!r}; expected one of '
                         f'{", ".join(NODE_CLASSES)}') from None
    return getattr(importlib.import_module(module), cls)


class _Signals:
    """Stop and quiesce requests, set by signal handlers and read by the spin loop."""

    def __init__(self) -> None:
        self.stop = 0
        self.quiesce = False
        self.report = False
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGUSR1, self._on_quiesce)
        signal.signal(signal.SIGUSR2, self._on_report)

    def _on_stop(self, signum, frame) -> None:
        self.stop = signum

    def _on_quiesce(self, signum, frame) -> None:
        self.quiesce = True

    def _on_report(self, signum, frame) -> None:
        self.report = True


def parse_args(argv: List[str]) -> argparse.Namespace:
    """Parse the container's own arguments (the ``--ros-args`` part is removed first)."""
    ap = argparse.ArgumentParser(prog='composed', description=__doc__.split('\n\n')[0])
    ap.add_argument('--nodes', default=','.join(DEFAULT_NODES),
                    help='comma-separated node names, constructed in this order: '
                         + ', '.join(NODE_CLASSES) + f' (default: {",".join(DEFAULT_NODES)})')
    return ap.parse_args(argv)


def _spin_for(executor: SingleThreadedExecutor, seconds: float) -> None:
    """Serve callbacks for ``seconds`` (errors of a dying node are ignored)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            executor.spin_once(timeout_sec=0.05)
        except (SystemExit, KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:  # noqa: BLE001  (a node failing during shutdown must not hang us)
            break


def _report(nodes: List[Node]) -> None:
    """Publish the status of every node that has ``publish_diagnostics``."""
    for node in nodes:
        publish = getattr(node, 'publish_diagnostics', None)
        if publish is not None:
            try:
                publish()
            except Exception as exc:  # noqa: BLE001  (report the others anyway)
                print(f'composed: diagnostics of {node.get_name()} failed: {exc}',
                      file=sys.stderr, flush=True)


def _shutdown(nodes: List[Node], executor: Optional[SingleThreadedExecutor],
              recorders: Sequence[Node] = ()) -> None:
    """Final diagnostics, recorder counts, close and destroy every node."""
    if executor is not None:
        _report(nodes)
        _spin_for(executor, FINAL_SPIN)
    for node in nodes:
        if node in recorders:  # last chunk, summary, footer; counts as mcap_recorder prints
            for topic, count in node.finish().items():
                print(f'{topic}: {count}')
            sys.stdout.flush()
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        node.destroy_node()


def main(argv: Optional[List[str]] = None) -> int:
    """Build the nodes, spin them on one executor until stopped; return the exit status."""
    argv = list(sys.argv if argv is None else argv)
    own = remove_ros_args(args=argv)[1:]
    try:
        args = parse_args(own)
        factories = [(name, node_factory(name)) for name in args.nodes.split(',') if name]
    except ValueError as exc:
        print(f'composed: error: {exc}', file=sys.stderr)
        return 2
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signals = _Signals()
    nodes: List[Node] = []
    recorders: List[Node] = []
    executor: Optional[SingleThreadedExecutor] = None
    profiler: Optional[cProfile.Profile] = None
    profile_path = None
    code = 0
    try:
        for name, factory in factories:
            nodes.append(factory())
            if name == 'recorder':
                recorders.append(nodes[-1])
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        spinner = Spinner(executor, nodes)  # the nodes' fast lanes, as run_node spins them
        print(f'composed: {", ".join(n.get_name() for n in nodes)} in one process '
              '(SingleThreadedExecutor)', flush=True)
        quiesced = False
        profile_path = os.environ.get(PROFILE_ENV)
        if profile_path:
            # CPU time of the executor thread: the blocking wait in rcl_wait does not count.
            profiler = cProfile.Profile(time.thread_time)
            profiler.enable()
        while not signals.stop and rclpy.ok():
            if signals.quiesce and not quiesced:
                for node in nodes:
                    for timer in list(node.timers):
                        timer.cancel()
                quiesced = True
                print('composed: quiesced (timers cancelled)', flush=True)
            if signals.report:
                signals.report = False
                _report(nodes)
            spinner.spin_once(SPIN_TIMEOUT)
    except SystemExit as exc:  # the lockstep simulator ends the run
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except AlmegaFtoError as exc:
        print(f'[ERROR] {exc}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile_path)
        try:
            _shutdown(nodes, executor, recorders)
        finally:
            rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
