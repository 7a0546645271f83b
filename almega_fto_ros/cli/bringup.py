"""``bringup``: the plain-Python startup script (there is no ``launch`` here).

Starts ``almega_sim``, ``effort_controller`` and ``fto_observer`` (and with ``--record`` the
``mcap_recorder``) as child processes with the system params file and a scenario, prefixes each
child's output with its name, prints a one-line status every second (sim time, state and
estimate rates, RMS estimation error over the last second, collision), and stops everything
cleanly on Ctrl-C / SIGTERM, after ``--duration``, or when a child dies (then it exits non-zero
and names the child; with ``--restart`` it restarts the child instead). In lockstep mode the
simulator ends the run when the scenario's duration is reached.

Children are started from argument lists (never through a shell). Discovery is limited to
this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the caller set the variable.

Examples::

    bringup                                   # paper scenario, real time, until Ctrl-C
    bringup --mode lockstep --duration 5 --record out/run.mcap
    bringup --scenario collision --rate 500 --domain-id 42
"""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import yaml

from ..core import params as P
from ..core.scenario import SYSTEM_FILE, parse_override, scenario_path
from ..errors import AlmegaFtoError, ParameterError
from ..resources import config_path

NODES = {
    P.SIM: 'almega_fto_ros.nodes.sim_node',
    P.CONTROLLER: 'almega_fto_ros.nodes.controller_node',
    P.OBSERVER: 'almega_fto_ros.nodes.observer_node',
}
RECORDER = ('mcap_recorder', 'almega_fto_ros.nodes.recorder_node')
STOP_TIMEOUT = 2.5
#: Default real-time rate [Hz]: what three rclpy processes sustain on two cores with margin
#: (README, "Rates and CPU"); lockstep runs at the params file's rate (1 kHz).
REALTIME_RATE = 250.0


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='paper_table1',
                    help='packaged scenario name or params file (default: paper_table1)')
    ap.add_argument('--params-file', help='system params file (default: the packaged one)')
    ap.add_argument('--mode', choices=('realtime', 'lockstep'), default='realtime')
    ap.add_argument('--rate', type=float,
                    help=f'control rate [Hz] (default: {REALTIME_RATE:g} in real time, the '
                         'params file in lockstep)')
    ap.add_argument('--duration', type=float, default=0.0,
                    help='stop after this long [s] (real time: wall clock; lockstep: sim '
                         'time, default the scenario duration); 0 = until Ctrl-C')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID for every node')
    ap.add_argument('--record', metavar='PATH', help='record every topic to this MCAP file')
    ap.add_argument('--overwrite', action='store_true', help='let --record replace a file')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter, e.g. fto_observer.alpha=0.8')
    ap.add_argument('--restart', action='store_true', help='restart a child that dies')
    ap.add_argument('--no-status', action='store_true',
                    help='no status line (saves the monitor subscriptions)')
    return ap.parse_args(argv)


class Child:
    """One child process with its output relayed line by line with a name prefix."""

    def __init__(self, name: str, cmd: List[str], env: Dict[str, str]) -> None:
        self.name, self.cmd, self.env = name, cmd, env
        self.proc: Optional[subprocess.Popen] = None
        self.restarts = 0
        self.start()

    def start(self) -> None:
        """Start (or restart) the process."""
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     text=True, bufsize=1)
        threading.Thread(target=self._relay, args=(self.proc,), daemon=True).start()

    def _relay(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            print(f'[{self.name}] {line.rstrip()}', flush=True)

    def poll(self) -> Optional[int]:
        """Return the exit code, or None while running."""
        return self.proc.poll()

    def stop(self, sig=signal.SIGINT) -> None:
        """Ask the process to stop."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)


class Monitor:
    """Status-line figures from the topics (rclpy node ``bringup_monitor``, raw-free)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool

        from ..nodes.common import STATE_QOS
        rclpy.init(args=[])
        self.rclpy = rclpy
        self.node = Node('bringup_monitor')
        self.truth: Dict[int, list] = {}
        self.sq_err = 0.0
        self.count_err = 0
        self.states = 0
        self.estimates = 0
        self.sim_time = 0.0
        self.collision = False
        self.node.create_subscription(JointState, '/almega_sim/true_disturbance',
                                      self.on_truth, STATE_QOS)
        self.node.create_subscription(JointState, '/fto_observer/external_joint_torques',
                                      self.on_estimate, STATE_QOS)
        self.node.create_subscription(Bool, '/fto_observer/collision', self.on_collision,
                                      STATE_QOS)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001  (shutdown races end the thread quietly)
            pass

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_truth(self, msg) -> None:
        """Keep the true disturbance by stamp."""
        ns = self._ns(msg)
        self.truth[ns] = list(msg.effort)
        self.states += 1
        self.sim_time = ns / 1e9
        if len(self.truth) > 5000:
            for k in sorted(self.truth)[:2500]:
                del self.truth[k]

    def on_estimate(self, msg) -> None:
        """Accumulate the squared error of the estimate against the truth of its stamp."""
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
        rms = (self.sq_err / self.count_err) ** 0.5 if self.count_err else float('nan')
        text = (f'[bringup] sim t={self.sim_time:8.3f} s  states {self.states / dt:7.1f}/s  '
                f'estimates {self.estimates / dt:7.1f}/s  rms err {rms:.4g} N·m  '
                f'collision {"YES" if self.collision else "no"}')
        self.states = self.estimates = self.count_err = 0
        self.sq_err = 0.0
        return text

    def close(self) -> None:
        """Stop the monitor node."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def child_commands(args: argparse.Namespace, workdir: str) -> Dict[str, List[str]]:
    """Return the command line of every child (writes an overrides file into workdir)."""
    system = args.params_file or str(config_path(SYSTEM_FILE))
    scenario = str(scenario_path(args.scenario))
    per_node: Dict[str, Dict[str, object]] = {node: {} for node in NODES}
    rate = args.rate or (REALTIME_RATE if args.mode == 'realtime' else None)
    for node in NODES:
        per_node[node]['mode'] = args.mode
        if rate:
            per_node[node]['rate_hz'] = float(rate)
    if args.mode == 'lockstep' and args.duration:
        per_node[P.SIM]['duration'] = float(args.duration)
    for text in args.set:
        node, name, value = parse_override(text)
        targets = NODES if node == '/**' else [node]
        for t in targets:
            per_node[t][name] = value
    # One merged params file per run: rcl keeps a parameter's first value when a later params
    # file gives it another type (a per-joint list over a scalar), and `-p name:=value` loses
    # to params files here; merging ourselves gives "later wins" for every value.
    merged = {}
    for node in NODES:
        values = P.node_params([system, scenario], node, per_node[node])
        merged[node] = {'ros__parameters': values}
    params_file = os.path.join(workdir, 'params.yaml')
    with open(params_file, 'w') as f:
        yaml.safe_dump(merged, f)
    cmds = {node: [sys.executable, '-m', module, '--ros-args', '--params-file', params_file]
            for node, module in NODES.items()}
    if args.record:
        path = Path(args.record)
        if path.exists() and not args.overwrite:
            raise ParameterError('--record', str(path), 'a path that does not exist yet '
                                 '(or --overwrite)')
        path.parent.mkdir(parents=True, exist_ok=True)
        cmds[RECORDER[0]] = [sys.executable, '-m', RECORDER[1], '--ros-args',
                             '-p', f'output:={path}',
                             '-p', f'overwrite:={"true" if args.overwrite else "false"}']
    return cmds


def run(args: argparse.Namespace) -> int:
    """Run the system; return the exit status."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            raise ParameterError('--domain-id', args.domain_id, '0..232')
        env['ROS_DOMAIN_ID'] = str(args.domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')
                       if k in env})
    with tempfile.TemporaryDirectory(prefix='almega_bringup_') as workdir:
        return supervise(args, child_commands(args, workdir), env)


def supervise(args: argparse.Namespace, cmds: Dict[str, List[str]], env: Dict[str, str]) -> int:
    """Start the children, print the status, stop everything; return the exit status."""
    stopping = threading.Event()

    def on_signal(signum, frame):
        stopping.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    # The recorder first, so that it subscribes before the data flows.
    order = [RECORDER[0]] * (RECORDER[0] in cmds) + list(NODES)
    children = {}
    for name in order:
        children[name] = Child(name, cmds[name], env)
        if name == RECORDER[0]:
            time.sleep(1.0)
    monitor = None if args.no_status else Monitor()
    started = ', '.join(f'{c.name} (pid {c.proc.pid})' for c in children.values())
    print(f'[bringup] started {started}; mode {args.mode}; '
          f'domain {env.get("ROS_DOMAIN_ID", "0")}', flush=True)
    code = 0
    t0 = time.monotonic()
    last = t0
    try:
        while not stopping.is_set():
            time.sleep(0.05)
            now = time.monotonic()
            if args.mode == 'realtime' and args.duration and now - t0 >= args.duration:
                break
            dead = [(c, c.poll()) for c in children.values() if c.poll() is not None]
            if dead:
                child, rc = dead[0]
                if child.name == P.SIM and rc == 0 and args.mode == 'lockstep':
                    print('[bringup] lockstep run complete', flush=True)
                    break
                if args.restart:
                    child.restarts += 1
                    print(f'[bringup] {child.name} exited with {rc}; restarting '
                          f'(restart {child.restarts})', flush=True)
                    child.start()
                    continue
                print(f'[bringup] {child.name} exited with {rc}; stopping everything',
                      flush=True)
                code = 1
                break
            if monitor is not None and now - last >= 1.0:
                print(monitor.line(now - last), flush=True)
                last = now
    finally:
        stop_all(children)
        if monitor is not None:
            monitor.close()
    return code


def stop_all(children: Dict[str, Child]) -> None:
    """SIGINT the simulator first (so the others do not see it starve), then the controller
    and observer, the recorder last (so it records to the end); SIGKILL stragglers."""
    order = [[children[n] for n in (P.SIM,) if n in children],
             [children[n] for n in (P.CONTROLLER, P.OBSERVER) if n in children],
             [children[n] for n in (RECORDER[0],) if n in children]]
    for group in order:
        for child in group:
            child.stop(signal.SIGINT)
        deadline = time.monotonic() + STOP_TIMEOUT
        for child in group:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f'[bringup] {child.name} did not stop in {STOP_TIMEOUT} s: killing',
                      flush=True)
                child.proc.kill()
                child.proc.wait()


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
