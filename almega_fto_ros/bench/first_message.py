"""Whether a writer's first message reaches a new reader: publishing once the READER sees the
writer, against once the WRITER has matched the reader (``lockstep_readers``).

Why a lockstep writer waits for its own matched count (``nodes/lockstep.py``): discovery is
not symmetric, and a reliable, volatile sample written before the writer has matched a reader
never reaches it. Two processes on their own domain (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``): the writer (a child) creates a reliable publisher on a new topic per trial; the
reader (this process) subscribes 0.2 s later, waits until its subscription sees the publisher
(``get_publisher_count``, what a reader-side gate checks) and tells the writer; the writer
publishes one message at once (``--gate reader``) or once its ``get_subscription_count`` is 1
(``--gate writer``) and says whether it had matched the reader; the reader waits 5 s for the
message.

    python -m almega_fto_ros.bench.first_message [TRIALS] [--gate reader|writer]   # 40, reader
"""

import argparse
import os
import subprocess
import sys
import time
from typing import List, Optional

#: The trials' domain (one of bench_ros's 201..232, away from the test suite's 1..200).
DOMAIN = 231
MODULE = 'almega_fto_ros.bench.first_message'
#: How long the reader waits for the message [s] (a repaired loss would come within the
#: middleware's heartbeat period, 3 s).
DELIVERY = 5.0


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE)


def writer() -> None:
    """The writer process: per line ``TOPIC GATE`` of stdin, a publisher, then one message."""
    import rclpy
    from std_msgs.msg import Bool
    rclpy.init()
    node = rclpy.create_node('first_message_writer')
    for line in sys.stdin:
        topic = line.strip()
        pub = node.create_publisher(Bool, topic, _qos())
        print('created', flush=True)
        gate = sys.stdin.readline().strip()
        end = time.monotonic() + 30.0
        while gate == 'writer' and pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.001)
        matched = pub.get_subscription_count()
        pub.publish(Bool(data=True))
        print(matched, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def run(trials: int, gate: str) -> tuple:
    """Run the trials; return (writer not matched at its publish, messages lost)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Bool
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    child = subprocess.Popen([sys.executable, '-m', MODULE, '--role', 'writer'], env=env,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    rclpy.init(domain_id=DOMAIN)
    node = rclpy.create_node('first_message_reader')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    unmatched = lost = 0
    try:
        for k in range(trials):
            child.stdin.write(f'/first_message_{gate}_{k}\n')
            child.stdin.flush()
            child.stdout.readline()
            time.sleep(0.2)                      # the writer exists well before the reader
            got: list = []
            sub = node.create_subscription(Bool, f'/first_message_{gate}_{k}', got.append,
                                           _qos())
            while sub.get_publisher_count() < 1:
                time.sleep(0.0001)
            child.stdin.write(f'{gate}\n')
            child.stdin.flush()
            matched = int(child.stdout.readline())
            end = time.monotonic() + DELIVERY
            while not got and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
            unmatched += matched == 0
            lost += not got
            print(f'trial {k + 1}: writer matched {matched}, '
                  f"{'delivered' if got else 'LOST'}", flush=True)
            node.destroy_subscription(sub)
    finally:
        child.stdin.close()
        child.wait(timeout=30)
        node.destroy_node()
        rclpy.try_shutdown()
    return unmatched, lost


def main(argv: Optional[List[str]] = None) -> int:
    """Run the trials of one gate; print the counts."""
    ap = argparse.ArgumentParser(prog=MODULE, description=__doc__.split('\n\n')[0])
    ap.add_argument('trials', type=int, nargs='?', default=40)
    ap.add_argument('--gate', choices=('reader', 'writer'), default='reader')
    ap.add_argument('--role', choices=('writer',), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        writer()
        return 0
    unmatched, lost = run(args.trials, args.gate)
    print(f'gate {args.gate}: the writer had not matched the reader at its publish in '
          f'{unmatched} of {args.trials} trials; {lost} first messages lost; load average '
          f'{os.getloadavg()[0]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
