"""``bringup``: the plain-Python startup script (there is no ``launch`` here).

Starts ``almega_sim``, ``effort_controller`` and ``fto_observer`` (and with ``--record`` the
``mcap_recorder``) as child processes with the system params file and a scenario, prefixes each
child's output with its name, prints a one-line status every second (sim time, state and
estimate rates, RMS estimation error over the last second, collision), and stops everything
cleanly on Ctrl-C / SIGTERM, after ``--duration``, or when a child dies. In lockstep mode the
simulator ends the run when the scenario's duration is reached.

Supervision (a dead child is named; ``--restart``, ``--max-restarts``; a child exiting with
status 2 refused its configuration and is never restarted; what a restart means for the
others; start and stop order): :mod:`almega_fto_ros.system.supervisor`. The merged params
file and the children's command lines: :mod:`almega_fto_ros.system.params`.

Exit status: 0 after Ctrl-C / SIGTERM / ``--duration`` / a complete lockstep run; 1 when a child
died (without ``--restart``, or beyond ``--max-restarts``) or the bag was left unfinished; 2 on a
configuration error (refused before any child starts, or reported by a child with status 2).

Children are started from argument lists (never through a shell). Discovery is limited to
this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the caller set the variable.
File paths given as parameters are checked before any child starts: a ``urdf_path`` that is
not a readable file, a ``--record`` path that exists (without ``--overwrite``), is a directory
or cannot be created are refused with one line naming the parameter (exit status 2).

Live view (``--live [PORT]``): the ``live`` node (:mod:`almega_fto_ros.nodes.live_node`)
starts first and serves every topic of the system to Foxglove on ``--live-host`` (default
127.0.0.1; another address is said loudly). Two hosts (``--only NODE[,NODE]``): only these
children start; a part without the simulator runs until Ctrl-C (or ``--duration`` in real
time); discovery then has to reach the other host (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``).

Recording (``--record PATH``): the recorder starts first, then the controller and the
observer; the simulator only once the recorder has subscribed to their topics, and its first
state waits for the recorder's ``/joint_states`` subscription too (``wait_subscribers`` + 1,
``start_settle`` >= 2 s), so the bag holds every sample from the first (about 2 s more
start-up). The bag is self-describing: its ``almega_fto_ros`` Metadata record holds the
scenario, the mode, the rate and the merged parameters of the three nodes (see
:data:`~almega_fto_ros.recording.run_config.METADATA_KEYS`), from which ``report`` rebuilds
the reference and the events. The recorder is stopped last and given
:data:`~almega_fto_ros.system.supervisor.RECORDER_STOP_TIMEOUT` to finish the file; bringup
then checks the bag's summary (exit status 1 if the bag was left unfinished) and, in lockstep,
that every per-sample topic has one message per state.

Examples::

    bringup                                   # paper scenario, real time, until Ctrl-C
    bringup --mode lockstep --duration 5 --record out/run.mcap
    bringup --scenario collision --rate 500 --domain-id 42
    bringup --live                            # and open ws://localhost:8765 in Foxglove
    bringup --only almega_sim,effort_controller   # this host's part; the other runs
                                                  # --only fto_observer,mcap_recorder
"""

import argparse
import sys
from typing import List, Optional

from ..core.params import LIVE_HOST, LIVE_PORT, REALTIME_RATE
from ..errors import AlmegaFtoError
from ..system.options import BringupOptions, MAX_RESTARTS
from ..system.supervisor import run_system


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='paper_table1',
                    help='packaged scenario name or params file (default: paper_table1)')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE',
                    help='params file layered over the scenario (repeatable; later wins), '
                         'e.g. the output of identify or calibrate')
    ap.add_argument('--system-file',
                    help='system params file under the scenario (default: the packaged one)')
    ap.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    ap.add_argument('--rate', type=float,
                    help=f'control rate [Hz] (default: {REALTIME_RATE:g} in real time, the '
                         'params file in lockstep)')
    ap.add_argument('--duration', type=float, default=0.0,
                    help='stop after this long [s] (real time: wall clock; lockstep: sim '
                         'time, default the scenario duration); 0 = until Ctrl-C')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID for every node')
    ap.add_argument('--namespace', default='', metavar='NS',
                    help='run the whole system in this namespace (e.g. /left_arm: topics '
                         '/left_arm/joint_states, ...; /clock and /diagnostics stay global)')
    ap.add_argument('--record', metavar='PATH',
                    help='record every topic to this MCAP file (self-describing: '
                         'report PATH scores it)')
    ap.add_argument('--overwrite', action='store_true', help='let --record replace a file')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter, e.g. fto_observer.alpha=0.8')
    ap.add_argument('--restart', action='store_true', help='restart a child that dies')
    ap.add_argument('--max-restarts', type=int, default=MAX_RESTARTS, metavar='N',
                    help='with --restart, give up (exit 1) when one child died more than N '
                         f'times (default {MAX_RESTARTS})')
    ap.add_argument('--live', type=int, nargs='?', const=LIVE_PORT, metavar='PORT',
                    help='serve every topic to Foxglove (WebSocket, foxglove-sdk) on '
                         f'127.0.0.1:PORT (default {LIVE_PORT}); config/'
                         'foxglove_layout.json plots the estimate against the truth')
    ap.add_argument('--live-host', default=LIVE_HOST, metavar='HOST',
                    help='address the live view binds to (default %(default)s: this machine '
                         'only; 0.0.0.0 opens it to the network, without authentication)')
    ap.add_argument('--only', metavar='NODE[,NODE]',
                    help='start only these children (almega_sim, effort_controller, '
                         'fto_observer, mcap_recorder, live): one part of the system on each '
                         'of two hosts (see docs/ROS.md, "Two machines")')
    ap.add_argument('--peer-recorder', action='store_true',
                    help="with --only: this system's recorder runs on the other host (its "
                         'bringup has --record); the simulator waits for it as for a local '
                         'one (its subscriptions in the graph, the start handshake; in '
                         'lockstep its progress gate)')
    ap.add_argument('--no-status', action='store_true',
                    help='no status line (saves the monitor subscriptions)')
    return ap.parse_args(argv)


def options(args: argparse.Namespace) -> BringupOptions:
    """Return the run's options of the parsed command line."""
    return BringupOptions(**vars(args))


def run(args: argparse.Namespace) -> int:
    """Run the system; return the exit status."""
    return run_system(options(args))


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    try:
        return run(args)
    except AlmegaFtoError as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
