"""When a publisher has matched a new subscription, against when a third process's graph shows it.

Why ``bringup``'s release may let ``start_settle`` count from the peers' match only
(``almega_sim.start_settle_from_call:=false``): bringup releases the simulator once its own
graph shows the recorder's subscriptions; if the publishers (the controller, the observer) had
matched them by then, their first messages reach the recorder. One trial, on its own domain
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), three processes as in bringup: ``pub`` creates a
reliable publisher on ``/match_lag`` and notes when ``get_subscription_count()`` reaches 1;
``sub`` (the recorder's part) subscribes once its graph shows the publisher; ``watch``
(bringup's part) notes when its graph shows ``sub``'s subscription. Each prints its system
clock time [s]; a positive lag is a publisher that matched after the graph showed the
subscription.

    python -m almega_fto_ros.bench.match_lag [TRIALS]     # default 8
"""

import os
import subprocess
import sys
import time
from typing import List, Optional

TOPIC = '/match_lag'
#: Domains of the trials (two of bench_ros's 201..232, away from the test suite's 1..200).
FIRST_DOMAIN = 229
MODULE = 'almega_fto_ros.bench.match_lag'


def role(name: str) -> None:
    """Run one of the three processes (``pub``, ``sub`` or ``watch``); print its time."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt64
    rclpy.init()
    node = rclpy.create_node(f'match_lag_{name}')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    end = time.monotonic() + 30.0
    if name == 'pub':
        pub = node.create_publisher(UInt64, TOPIC, qos)
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.001)
    elif name == 'sub':
        while not node.get_publishers_info_by_topic(TOPIC) and time.monotonic() < end:
            time.sleep(0.01)
        node.create_subscription(UInt64, TOPIC, lambda msg: None, qos)
    else:
        while time.monotonic() < end and not any(
                s.node_name == 'match_lag_sub'
                for s in node.get_subscriptions_info_by_topic(TOPIC)):
            time.sleep(0.002)
    print(time.time(), flush=True)
    time.sleep(3.0 if name == 'sub' else 0.5)   # the subscription stays while the others look
    node.destroy_node()
    rclpy.try_shutdown()


def trial(domain: int) -> float:
    """Run one trial; return publisher matched minus graph shows the subscription [s]."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs = {name: subprocess.Popen([sys.executable, '-m', MODULE, '--role', name], env=env,
                                    stdout=subprocess.PIPE, text=True)
             for name in ('watch', 'pub', 'sub')}
    times = {name: float(p.communicate(timeout=60)[0].split()[0]) for name, p in procs.items()}
    return times['pub'] - times['watch']


def main(argv: Optional[List[str]] = None) -> int:
    """Run the trials; print each lag and the largest."""
    argv = list(argv or [])
    if argv[:1] == ['--role']:
        role(argv[1])
        return 0
    trials = int(argv[0]) if argv else 8
    lags = []
    for k in range(trials):
        lags.append(trial(FIRST_DOMAIN + k % 2))
        print(f'trial {k + 1}: publisher matched {lags[-1]:+.3f} s after the graph showed the '
              'subscription', flush=True)
    print(f'largest: {max(lags):+.3f} s; load average {os.getloadavg()[0]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
