"""The live view (issue 15): ``bringup --live``, seen by an independent Foxglove WebSocket
client (test/foxclient.py: ``websockets`` + ``mcap_ros2``'s CDR decoder; the bag is read with
the ``mcap`` library, not ours)."""

import re
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from almega_fto_ros.system.live_layout import layout_json, layout_topics
from almega_fto_ros.resources import config_path

import soak
from foxclient import FoxgloveClient
from rostest import (Collector, OtherLoad, release_when_subscribed, ros_env, start, stop,
                     unique_domain)

NS = 1_000_000_000
ESTIMATE = '/fto_observer/external_joint_torques'
TRUTH = '/almega_sim/true_disturbance'
STATES = '/joint_states'
#: The share of the fast client's steps that must be one period, up to CI's load
#: (test_live_reconnect_and_slow_client).
LIVE_ONE_PERIOD = 0.99
URL = re.compile(r'live view on (ws://127\.0\.0\.1:\d+)')


def _wait_log(log: Path, pattern, timeout: float, proc=None) -> re.Match:
    """Wait for a line matching ``pattern`` in ``log``; return the match."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        match = re.search(pattern, log.read_text()) if log.exists() else None
        if match:
            return match
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f'{pattern!r} not in the log within {timeout} s:\n'
                         + (log.read_text()[-3000:] if log.exists() else ''))


def _stamp(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def _bag_payloads(path: Path, topic: str) -> dict:
    """``{header stamp [ns]: CDR bytes}`` of ``topic`` in the bag, read with the mcap library
    (stamp from the bytes: sec int32 and nanosec uint32 after the 4-byte CDR header)."""
    out = {}
    with open(path, 'rb') as f:
        for _, _, message in make_reader(f).iter_messages(topics=[topic]):
            data = bytes(message.data)
            sec = int.from_bytes(data[4:8], 'little', signed=True)
            out[sec * NS + int.from_bytes(data[8:12], 'little')] = data
    return out


def test_layout_files_are_what_the_command_writes():
    """The packaged Foxglove layouts are the generator's output (3 and 6 axes), and every
    topic they plot is one the system publishes."""
    for name, joints in (('foxglove_layout.json', 3), ('foxglove_layout_almega16.json', 6)):
        text = config_path(name).read_text(encoding='utf-8')
        assert text == layout_json(joints), f'{name}: run foxglove_layout --joints {joints}'
        assert layout_topics(text) == sorted([ESTIMATE, TRUTH, '/fto_observer/collision',
                                              '/fto_observer/external_wrench'])
        assert text.count('.effort[') == 2 * joints
    assert '/left_arm/fto_observer/collision' in layout_json(3, '/left_arm')


def test_live_client_sees_the_bag_values(tmp_path):
    """A lockstep run with ``--record`` and ``--live``: an independent client that subscribes
    the estimate and the truth receives (nearly) every state's message, each byte for byte the
    bag's message of that stamp, with the advertised ros2msg schema decoding to the bag's
    values; the run itself is unaffected (published = recorded on every per-sample topic).
    The simulator starts paused and the test releases it once the graph shows the live view
    and the recorder subscribed (docs/ROS.md, "Live view (Foxglove)": a lockstep run is over
    in seconds)."""
    domain = unique_domain()
    log = tmp_path / 'bringup.log'
    bag = tmp_path / 'run.mcap'
    col = Collector(domain, {})
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'default', '--mode',
                  'lockstep', '--duration', '1', '--no-status', '--record', str(bag),
                  '--live', '0', '--set', 'almega_sim.start_paused=true'], ros_env(domain), log)
    client = None
    try:
        url = _wait_log(log, URL, 120, proc).group(1)
        client = FoxgloveClient(url, [ESTIMATE, TRUTH])
        release_when_subscribed(col, {ESTIMATE: ['live', 'mcap_recorder'],
                                      TRUTH: ['live', 'mcap_recorder'],
                                      STATES: ['mcap_recorder']})
        assert proc.wait(240) == 0, log.read_text()[-3000:]
        assert client.closed.wait(30), 'the server did not close the connection at the end'
    finally:
        stop(proc)
        col.close()
        if client is not None:
            client.close()
    text = log.read_text()
    assert 'published = recorded: 1001 messages' in text, text[-2000:]
    info = client.server_info
    assert info['supportedEncodings'] == ['cdr'], info
    channels = client.advertised()
    for topic, schema_name in ((ESTIMATE, 'sensor_msgs/msg/JointState'),
                               (TRUTH, 'sensor_msgs/msg/JointState')):
        assert channels[topic]['schemaName'] == schema_name
        assert channels[topic]['schemaEncoding'] == 'ros2msg'
        assert 'MSG: std_msgs/Header' in channels[topic]['schema']
        recorded = _bag_payloads(bag, topic)
        assert len(recorded) == 1001
        received = client.decode(topic)
        assert len(received) >= 0.95 * len(recorded), (topic, len(received))
        stamps = [_stamp(m) for _, m in received]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        for payload, msg in received:
            assert payload == recorded[_stamp(msg)], topic  # raw: the bag's bytes
        # the decoded values are the bag's (decoded by our reader, independently)
        from almega_fto_ros.recording.reader import read_bag
        ours = {_stamp(m.msg): np.array(m.msg.effort) for m in read_bag(bag, [topic])}
        for _, msg in received:
            np.testing.assert_array_equal(np.array(msg.effort), ours[_stamp(msg)])
    assert max(abs(e) for _, m in client.decode(ESTIMATE) for e in m.effort) > 0.1


@pytest.mark.deadline('the live view forwards the states to a client that keeps up, at '
                      '250 Hz, 99 % of the steps one period (README, the live view)')
def test_live_reconnect_and_slow_client(tmp_path):
    """Real time at 250 Hz with ``--live``: a client that disconnects and reconnects mid-run
    gets the same session and channels and the stream from where it is now; a client that
    stops reading (small receive window, with a 5 MB/s topic subscribed) is reported by the
    bridge as slow, with its address; meanwhile a third client receives every state without a
    gap and the simulator goes on stepping (its rate with the live view is a benchmark row:
    bench/live_bridge.py, a target of ``bench``'s table). "Without a gap" is a real-time
    figure: up to CI's one busy core (:data:`rostest.CI_LOAD`) 99 % of the fast client's
    steps must be one period (:data:`LIVE_ONE_PERIOD`), with more other load 95 %, the rest
    whole periods, in order. (Every step was the bound until 2026-12-25: three of about
    twenty CI runs under one busy core had one stall, a 40-72 ms step in 1411-1810, the
    test's own client sharing the two cores.)"""
    domain = unique_domain()
    log = tmp_path / 'bringup.log'
    env = ros_env(domain)
    load = OtherLoad().start()
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'default', '--no-status',
                  '--rate', '250', '--live', '0', '--set', 'live.backlog=256'], env, log)
    clients = []
    bulk = None
    try:
        url = _wait_log(log, URL, 120, proc).group(1)
        fast = FoxgloveClient(url, [STATES, ESTIMATE])
        clients.append(fast)
        assert fast.wait_for(STATES, 100, 120), log.read_text()[-3000:]
        # -- reconnect
        first = FoxgloveClient(url, [ESTIMATE])
        clients.append(first)
        assert first.wait_for(ESTIMATE, 100, 60)
        first.close()
        _wait_log(log, rf'unregistered client 127\.0\.0\.1:{first.local[1]}\b', 30)
        again = FoxgloveClient(url, [ESTIMATE])
        clients.append(again)
        assert again.wait_for(ESTIMATE, 100, 60)
        assert again.server_info['sessionId'] == first.server_info['sessionId']
        assert (again.advertised()[ESTIMATE]['id'] == first.advertised()[ESTIMATE]['id'])
        before = [_stamp(m) for _, m in first.decode(ESTIMATE)]
        after = [_stamp(m) for _, m in again.decode(ESTIMATE)]
        assert after[0] > before[-1]  # the live stream, not a replay of what it missed
        assert np.all(np.diff(after) > 0)
        # -- a slow client: a bulk topic (5 MB/s) fills its buffers within seconds
        bulk = Collector(domain, {})
        from std_msgs.msg import String
        pub = bulk.node.create_publisher(String, '/test_bulk', 10)
        payload = String(data='x' * 50000)
        slow = FoxgloveClient(url, ['/test_bulk', STATES], slow=True)
        clients.append(slow)
        end = time.monotonic() + 60
        while not slow._all_subscribed() and time.monotonic() < end:
            time.sleep(0.02)
        assert slow._all_subscribed(), slow.advertised().keys()
        # paused once the node forwards the topic to it (its subscription accepted)
        _wait_log(log, r'forwarding /test_bulk \(a client subscribed\)', 60, proc)
        slow.pause()
        published = [0]

        def publish_bulk():
            pub.publish(payload)
            published[0] += 1
        timer = bulk.node.create_timer(0.01, publish_bulk)
        try:
            match = _wait_log(log, r'client (127\.0\.0\.1:\d+) reads slower than the '
                              'system publishes', 120, proc)
        except AssertionError as exc:
            raise AssertionError(f'{published[0]} bulk messages published, '
                                 f"{slow.count('/test_bulk')} received by the slow client, "
                                 f'{bulk.node.count_subscribers("/test_bulk")} ROS '
                                 f'subscriber(s)\n{exc}') from None
        assert match.group(1) == f'127.0.0.1:{slow.local[1]}', match.group(0)
        timer.cancel()
        states_at_report = fast.count(STATES)
        assert fast.wait_for(STATES, states_at_report + 250, 60)  # the system goes on
        slow.resume()  # it catches up: every bulk message is then delivered or dropped
        target = _stamp(fast.decode(STATES)[-1][1])
        end = time.monotonic() + 60
        while time.monotonic() < end:
            got = slow.decode(STATES)
            if got and _stamp(got[-1][1]) >= target:
                break
            time.sleep(0.05)
        else:
            raise AssertionError('the slow client did not catch up after resuming')
    finally:
        code = stop(proc, timeout=30)
        load.stop()
        for c in clients:
            c.close()
        if bulk is not None:
            bulk.close()
    text = log.read_text()
    assert code == 0, text[-3000:]
    # the fast client: every state from its first, without a gap (4 ms steps)
    stamps = np.array([_stamp(m) for _, m in fast.decode(STATES)])
    steps = np.diff(stamps)
    steps = steps[np.argmax(steps > 0):]  # (the initial state is held until the first command)
    assert steps.size > 500 and np.all(steps % 4_000_000 == 0) and np.all(steps > 0), (
        np.unique(steps))
    one_period = float(np.mean(steps == 4_000_000))
    assert one_period >= load.bound(LIVE_ONE_PERIOD, 0.95), (
        np.unique(steps, return_counts=True), f'other load {load.cores} cores')
    # the slow client lost bulk messages (the oldest were dropped for it), in order otherwise
    got = [_stamp(m) for _, m in slow.decode(STATES)]
    assert got == sorted(got)
    assert slow.count('/test_bulk') < published[0], (slow.count('/test_bulk'), published)
    final = re.search(r'\[live\].*final counts: clients \d+, connections (\d+), channels '
                      r'(\d+), forwarding \d+, received (\d+), forwarded (\d+), '
                      r'slow_client_events (\d+)', text)
    assert final, text[-2000:]
    connections, channels, received, forwarded, slow_events = map(int, final.groups())
    assert connections == 4 and slow_events >= 1 and forwarded <= received
    assert channels >= 8
    # the simulator's final counts: it stepped at least as often as the fast client saw states
    counts = soak.parse_counts(text)
    assert int(counts.get('states_published', -1)) >= len(stamps), text[-2000:]


@pytest.mark.parametrize('host,loud', [('127.0.0.1', False), ('0.0.0.0', True)])
def test_live_host_is_said(tmp_path, host, loud):
    """The live node alone: on loopback it says "this machine only"; on any other address it
    says loudly that every topic is readable from the network. A bad host is refused."""
    env = ros_env(unique_domain())
    log = tmp_path / 'live.log'
    proc = start(['-m', 'almega_fto_ros.nodes.live_node', '--ros-args', '-p', 'port:=0',
                  '-p', f'host:={host}'], env, log)
    try:
        line = _wait_log(log, r'(?i).*live view.*', 60, proc).group(0)
    finally:
        stop(proc)
    assert ('OPEN TO THE NETWORK' in line) == loud, line
    bad = start(['-m', 'almega_fto_ros.nodes.live_node', '--ros-args', '-p',
                 'host:=not an address'], env, tmp_path / 'bad.log')
    assert bad.wait(60) == 2
    assert "'live.host' = 'not an address'" in (tmp_path / 'bad.log').read_text()


def test_a_refused_channel_is_advertised_again(monkeypatch):
    """foxglove-sdk 0.30 can refuse a subscription to a channel it has just advertised (a race
    in its server, seen once in ten runs on a loaded machine): the node then advertises the
    topic again under a new id, the client subscribes to that, and the messages flow."""
    import logging
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import String
    from almega_fto_ros.nodes.executor import Spinner
    from almega_fto_ros.nodes.live_node import LiveNode
    monkeypatch.setenv('ROS_DOMAIN_ID', str(unique_domain()))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    rclpy.init(context=context)
    node = LiveNode(context=context, parameter_overrides=[
        Parameter('port', value=0), Parameter('topics', value=['/test_refused'])])
    pub = node.create_publisher(String, '/test_refused', 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = Spinner(executor, [node])
    client = None

    def spin_until(predicate, timeout=30.0):
        end = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < end, 'timed out'
            spinner.spin_once(0.02)
            pub.publish(String(data='hello'))
    try:
        client = FoxgloveClient(f'ws://127.0.0.1:{node.view.port}', ['/test_refused'])
        spin_until(lambda: client.count('/test_refused') > 0)
        # the channel as the node has it now (on a loaded machine the SDK's own race may
        # already have made the node advertise it again)
        first = node._channels['/test_refused'][2].id()
        before = node.readvertised
        logging.getLogger('foxglove.websocket.server').error(
            'Client 127.0.0.1:1 attempted to subscribe to unknown channel: %d', first)
        spin_until(lambda: node.readvertised > before)
        # (between the unadvertise and the new advertisement the client has no channel)
        spin_until(lambda: client.advertised().get('/test_refused', {'id': first})['id']
                   != first)
        spin_until(lambda: node.counters()['forwarding'] == 1)  # the client subscribed anew
        count = client.count('/test_refused')
        spin_until(lambda: client.count('/test_refused') > count + 5)
    finally:
        if client is not None:
            client.close()
        node.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
