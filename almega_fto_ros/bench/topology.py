"""What a ROS benchmark run starts: params files and the commands of ours and of the floor.

Ours are configured as ``bringup`` configures them (its merged params file and its commands,
:func:`almega_fto_ros.system.params.child_commands`), with every output of the observer with
every state; the floor (:mod:`almega_fto_ros.bench.floor_nodes`) gets the same rate and the
same start handshake. Every node runs in a :mod:`~almega_fto_ros.bench.composed` container:
one per node in the ``processes`` layout, all in one in the ``composed`` layout; the
recorder, when there is one, is ``bringup``'s ``mcap_recorder`` command.
"""

import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

from ..system.options import BringupOptions
from ..system.params import child_commands, RECORD_START_SETTLE, RECORDER
from ..system.supervisor import RECORDED_BEFORE_START
from ..system.watch import recorder_missing
from .common import BenchError, node_names
from .processes import Proc, container_cmd

#: One process of a run: ``(label, command, is_container)``.
Spec = List[Tuple[str, List[str], bool]]


def our_params(workdir: Path, **options) -> Tuple[str, Dict[str, List[str]]]:
    """Write the merged params file as ``bringup`` does; return it and bringup's commands.

    ``options``: the fields of :class:`~almega_fto_ros.system.options.BringupOptions` other
    than the defaults (the scenario is ``paper_table1``, no status line). The simulator is
    not started paused (``bringup --record`` releases it; here it starts after the recorder
    is ready, :func:`start_processes`).
    """
    options['set'] = list(options.get('set', ())) + ['almega_sim.start_paused=false']
    run = BringupOptions(scenario='paper_table1', no_status=True, **options)
    cmds = child_commands(run, str(workdir))
    return str(workdir / 'params.yaml'), cmds


def floor_params(workdir: Path, rate: float, record: bool) -> str:
    """Write the floor's params file (rate; the simulator's start handshake as ours)."""
    sim = {'rate_hz': float(rate), 'wait_subscribers': 3 if record else 2,
           'start_settle': RECORD_START_SETTLE if record else 0.5}
    path = workdir / 'floor_params.yaml'
    path.write_text(yaml.safe_dump({'floor_sim': {'ros__parameters': sim}}))
    return str(path)


def realtime_spec(kind: str, layout: str, record: bool, rate: float,
                  workdir: Path) -> Tuple[Spec, Dict[str, str]]:
    """Return the processes of a real-time run (start order) and the node names.

    Each entry is ``(label, command, is_container)``; the simulator (or the container holding
    it) comes last, so its start handshake sees the others.
    """
    if kind == 'ours':
        # every output with every state (output_rate_hz 0): the floor's graph, message for
        # message, whatever the rate (the observer's default lowers three outputs to 250 Hz)
        params, cmds = our_params(workdir, rate=float(rate),
                                  set=['fto_observer.output_rate_hz=0.0'],
                                  record=str(workdir / 'run.mcap') if record else None)
        procs = []
        if record:
            procs.append(('mcap_recorder', cmds[RECORDER[0]], False))
        if layout == 'composed':
            procs.append(('composed', container_cmd(['observer', 'controller', 'sim'], params),
                          True))
        else:
            procs += [(name, container_cmd([name], params), True)
                      for name in ('observer', 'controller', 'sim')]
        return procs, node_names(kind)
    params = floor_params(workdir, rate, record)
    nodes = (['floor_recorder'] if record else []) + ['floor_observer', 'floor_relay']
    if layout == 'composed':
        procs = [('composed', container_cmd(nodes + ['floor_sim'], params), True)]
    else:
        procs = [(name, container_cmd([name], params), True) for name in nodes + ['floor_sim']]
    return procs, node_names(kind)


def start_processes(spec: Spec, env: Dict[str, str], workdir: Path, procs: List[Proc],
                    record_kind: Optional[str], node=None) -> List[Proc]:
    """Start the processes of ``spec`` in order, appending each to ``procs`` as it starts (so
    that the caller's cleanup stops them even when a later one fails); with our recorder,
    start the simulator only once the graph (as the rclpy ``node`` sees it) shows the
    recorder subscribed to the controller's and the observer's topics."""
    for label, cmd, container in spec:
        if record_kind == 'ours' and label in ('sim', 'composed') and procs:
            wait_recorder(node, procs)
        procs.append(Proc(label, cmd, env, workdir / f'{label}.log', container))
    return procs


def wait_recorder(node, procs: Sequence[Proc], timeout: float = 30.0) -> None:
    """Wait until the graph (as the rclpy ``node`` sees it) shows ``mcap_recorder``
    subscribed to each topic bringup waits for (:data:`RECORDED_BEFORE_START`).

    In the composed layout there is no observer publisher before the container starts, so
    the wait is skipped there (the simulator's handshake waits for the recorder's
    ``/joint_states`` subscription and ``start_settle`` covers the rest).
    """
    if len(procs) < 3:
        return
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not recorder_missing(node, RECORDED_BEFORE_START):
            return
        for p in procs:
            if not p.alive():
                raise BenchError(f'{p.name} exited with {p.popen.returncode} before the '
                                 'recorder was ready')
        time.sleep(0.05)
    raise BenchError(f'the recorder did not subscribe to '
                     f'{recorder_missing(node, RECORDED_BEFORE_START)} in {timeout:g} s')
