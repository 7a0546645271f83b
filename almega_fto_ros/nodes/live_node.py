"""Node ``live``: the system's topics in Foxglove, live, over the Foxglove WebSocket protocol.

A stand-in for ``foxglove_bridge`` where it is not installed (pip-only ROS), built on the SDK
Foxglove maintains (``foxglove-sdk``): a WebSocket server that advertises every topic of the
system as a channel with its ``ros2msg`` schema (the recorder's schema code,
:mod:`almega_fto_ros.recording.schema`) and message encoding ``cdr``, and forwards each
message's CDR bytes as received (raw subscriptions: no decode, no re-encode). Foxglove's ROS 2
decoding then shows them as it does through foxglove_bridge (open
``ws://localhost:8765`` as a "Foxglove WebSocket" connection; the layout
``config/foxglove_layout.json`` plots the estimate against the truth).

Parameters (all read-only):
    host (string): Address the server binds to (default ``127.0.0.1``: this machine only).
        Anything else is logged as a warning: every topic is then readable by whoever reaches
        the port (the protocol has no authentication).
    port (int): TCP port (default 8765, Foxglove's; 0 for any free port, logged).
    topics (string[]): Topics to forward; empty for every topic that has a publisher (in a
        namespace: every topic under it, and the global ones), picked up as they appear.
    discovery_period (double): How often to look for new topics [s] (default 0.5).
    qos_depth (int): Keep-last depth of the subscriptions (default 100).
    backlog (int): Messages the server buffers per client (default 1024). A client that
        reads slower than the system publishes (a laptop on Wi-Fi) fills its buffer; the SDK
        then drops that client's oldest messages, and only its: the system and the other
        clients are unaffected, nothing waits for a client.

Every topic is advertised as soon as it has a publisher; the node subscribes it (raw, with the
QoS that matches its publishers) only while at least one client subscribes its channel, and
drops the subscription after the last one leaves, as foxglove_bridge does: a live view that
nobody watches costs no DDS traffic. The per-message path is a raw take and one
``Channel.log`` (the SDK copies the bytes and queues them per subscribed client, off the
Python thread). ``/diagnostics`` (every second): clients, channels, messages received and
forwarded, and ``slow_client_events``: the SDK reports a client whose buffer is full (it logs
"outbox for client ... full", at most every 30 s per process); the node counts those reports and
logs each with the client's address. The SDK exposes no per-message drop count, so the node does
not claim one (see docs/ROS.md, "Live view (Foxglove)").
"""

import ipaddress
from collections import deque
import logging
import re
import sys
import threading
import time
from typing import Callable, Dict, List, Optional, Set

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from .diagnostics import diagnostics_message, OK, WARN
from .executor import FastLane, run_node, steady_timer
from .parameters import declare_plain
from .graph import GraphTopics, import_type, request_qos
from ..core import params as P
from ..errors import ParameterError
from ..recording.schema import SchemaBuilder, SchemaError

NODE_NAME = 'live'
DEFAULT_BACKLOG = 1024
#: How often the node applies the clients' subscribe/unsubscribe requests [s].
FOLLOW_PERIOD = 0.05
#: The SDK's loggers (its Rust log records reach Python's logging under these names).
SDK_LOGGER = 'foxglove'
_SLOW = re.compile(r'outbox for client (\S+) full')
_CLIENT = re.compile(r'^(Registered|Unregistered) client (\S+)')
_REFUSED = re.compile(r'attempted to subscribe to unknown channel: (\d+)')


def is_loopback(host: str) -> bool:
    """Return whether ``host`` (an address or ``localhost``) is this machine only."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class SdkEvents(logging.Handler):
    """Takes the SDK's log records: client connections and slow-client reports.

    Args:
        log: Where to say what happened (``(level, text)``; the node's logger).
    """

    def __init__(self, log: Callable[[int, str], None]) -> None:
        super().__init__(logging.INFO)
        self._log = log
        self.mutex = threading.Lock()
        self.clients: Set[str] = set()
        self.connections = 0
        self.slow_client_events = 0
        self.slow_clients: List[str] = []
        self.refused: deque = deque()

    def emit(self, record: logging.LogRecord) -> None:
        """Count a record that matters; pass warnings and errors on to the node's log."""
        text = record.getMessage()
        slow = _SLOW.search(text)
        client = _CLIENT.search(text)
        refused = _REFUSED.search(text)
        if refused:  # advertised, yet refused: see LiveNode.follow_clients
            self.refused.append(int(refused.group(1)))
        with self.mutex:
            if slow:
                self.slow_client_events += 1
                self.slow_clients.append(slow.group(1))
            elif client and client.group(1) == 'Registered':
                self.connections += 1
                self.clients.add(client.group(2))
            elif client:
                self.clients.discard(client.group(2))
        if slow:
            self._log(logging.WARNING,
                      f'client {slow.group(1)} reads slower than the system publishes: its '
                      'buffer (backlog) is full and the SDK drops its oldest messages (the '
                      'system and the other clients are unaffected)')
        elif client:
            self._log(logging.INFO, f'{client.group(1).lower()} client {client.group(2)} '
                      f'({len(self.clients)} connected)')
        elif record.levelno >= logging.WARNING:  # a client that went away is no error here
            level = logging.INFO if text.startswith('Error receiving from client') else \
                record.levelno
            self._log(level, f'foxglove-sdk: {text}')


class Watchers:
    """The SDK's server listener: which channels clients subscribe, queued for the node's
    thread (the SDK calls from its own threads)."""

    def __init__(self) -> None:
        self.pending: deque = deque()

    def on_subscribe(self, client, channel) -> None:
        """A client subscribed ``channel``."""
        self.pending.append((channel.topic, channel.id, 1))

    def on_unsubscribe(self, client, channel) -> None:
        """A client unsubscribed ``channel`` (or went away)."""
        self.pending.append((channel.topic, channel.id, -1))


class LiveView:
    """The Foxglove WebSocket server of a node and its channels (one per forwarded topic).

    Args:
        host: Address to bind [IP or ``localhost``].
        port: TCP port (0: any free one).
        backlog: Messages buffered per client.
        log: ``(level, text)`` sink for the server's events.
        name: The server name clients show.
    """

    def __init__(self, host: str, port: int, backlog: int,
                 log: Callable[[int, str], None], name: str = 'almega_fto_ros') -> None:
        import foxglove
        self._foxglove = foxglove
        self.events = SdkEvents(log)
        sdk_log = logging.getLogger(SDK_LOGGER)
        sdk_log.setLevel(logging.INFO)
        sdk_log.propagate = False
        sdk_log.addHandler(self.events)
        self.context = foxglove.Context()
        self.watchers = Watchers()
        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context,
                server_listener=self.watchers,
                message_backlog_size=backlog, supported_encodings=['cdr'])
        except Exception as exc:  # noqa: BLE001  (the SDK raises its own error types)
            sdk_log.removeHandler(self.events)
            raise ParameterError(f'{NODE_NAME}.port', port,
                                 f'a free TCP port on {host} ({exc})') from None
        self._schemas = SchemaBuilder()

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self.server.port)

    def advertise(self, topic: str, type_name: str):
        """Create the channel of ``topic`` (schema ``ros2msg``, encoding ``cdr``); return it.

        Raises:
            SchemaError: The type's .msg definition cannot be found.
        """
        schema = self._schemas.schema(type_name)
        channel = self._foxglove.Channel(
            topic, message_encoding='cdr', context=self.context,
            schema=self._foxglove.Schema(name=schema.name, encoding='ros2msg',
                                         data=schema.text.encode()))
        return channel

    def close(self) -> None:
        """Stop the server (clients are disconnected) and release the SDK's log records."""
        self.server.stop()
        logging.getLogger(SDK_LOGGER).removeHandler(self.events)


class LiveNode(Node):
    """Forwards the system's topics to Foxglove clients; see the module docstring.

    Raises:
        ParameterError: A parameter is out of range, or the port cannot be opened.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        host = declare_plain(self, 'host', P.LIVE_HOST, 'Address the WebSocket server '
                             'binds to', 'an IP address or localhost')
        if host != 'localhost':
            try:
                ipaddress.ip_address(host)
            except ValueError:
                raise ParameterError(f'{NODE_NAME}.host', host,
                                     'an IP address (e.g. 127.0.0.1, 0.0.0.0) or '
                                     'localhost') from None
        port = declare_plain(self, 'port', P.LIVE_PORT, 'TCP port (0: any free port)',
                             'an integer in [0, 65535]', integer_range=(0, 65535))
        topics = declare_plain(self, 'topics', [], 'Topics to forward; empty for every '
                               'topic', 'a list of topic names', string_array=True)
        discovery = declare_plain(self, 'discovery_period', 0.5,
                                  'How often to look for new topics [s]',
                                  'a number in [0.01, 3600] [s]',
                                  float_range=(0.01, 3600.0))
        self._depth = declare_plain(self, 'qos_depth', 100, 'Keep-last depth of the '
                                    'subscriptions', 'an integer in [1, 100000]',
                                    integer_range=(1, 100000))
        backlog = declare_plain(self, 'backlog', DEFAULT_BACKLOG, 'Messages buffered per '
                                'client before its oldest are dropped',
                                'an integer in [1, 1000000]', integer_range=(1, 1000000))
        self._graph = GraphTopics(self, topics)
        self.view = LiveView(host, port, backlog, self._log, name=f'almega_fto_ros '
                             f'{self.get_fully_qualified_name()}')
        self.url = f'ws://{host}:{self.view.port}'
        if is_loopback(host):
            self.get_logger().info(f'live view on {self.url} (this machine only; open '
                                   'it in Foxglove as a Foxglove WebSocket connection)')
        else:
            self.get_logger().warning(
                f'LIVE VIEW OPEN TO THE NETWORK on {self.url}: every topic of this system '
                'is readable by anyone who reaches this port (no authentication)')
        self.received: Dict[str, int] = {}
        self.forwarded: Dict[str, int] = {}
        self._subs: Dict[str, object] = {}
        self._channels: Dict[str, tuple] = {}  # topic: (message class, type name, channel)
        self._watching: Dict[str, int] = {}
        self.readvertised = 0
        self.fast_lane = FastLane([])
        self._diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.discover()
        self._discovery_timer = steady_timer(self, discovery, self.discover)
        self._diag_timer = steady_timer(self, 1.0, self.publish_diagnostics)
        self._follow_timer = steady_timer(self, FOLLOW_PERIOD, self.follow_clients)

    def _log(self, level: int, text: str) -> None:
        logger = self.get_logger()
        if level >= logging.ERROR:
            logger.error(text)
        elif level >= logging.WARNING:
            logger.warning(text)
        else:
            logger.info(text)

    def discover(self) -> None:
        """Advertise every wanted topic that has a publisher, once."""
        for topic, type_name, _ in self._graph.new():
            try:
                msg_type = import_type(type_name)
                self._channels[topic] = (msg_type, type_name,
                                         self.view.advertise(topic, type_name))
            except (SchemaError, ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warning(f'not forwarding {topic} [{type_name}]: {exc}')
                continue
            self.received.setdefault(topic, 0)
            self.forwarded.setdefault(topic, 0)
            self.get_logger().info(f'advertising {topic} [{type_name}]')

    def follow_clients(self) -> None:
        """Subscribe a topic while at least one client subscribes its channel (as
        foxglove_bridge does: nobody watching costs nothing); unsubscribe after the last.

        The SDK (0.30) can refuse a subscription to a channel it has just advertised ("attempted
        to subscribe to unknown channel", a race inside its server, seen on a loaded machine):
        such a channel is advertised once more under a new id, to which clients (Foxglove
        among them) subscribe again.
        """
        pending = self.view.watchers.pending
        while pending:
            topic, channel_id, change = pending.popleft()
            entry = self._channels.get(topic)
            if entry is None or entry[2].id() != channel_id:
                continue  # a channel advertised again since
            count = max(self._watching.get(topic, 0) + change, 0)
            self._watching[topic] = count
            if count > 0 and topic not in self._subs:
                msg_type, _, channel = entry
                publishers = self.get_publishers_info_by_topic(topic)
                sub = self.create_subscription(msg_type, topic, self._callback(topic, channel),
                                               request_qos(publishers, self._depth), raw=True)
                self._subs[topic] = sub
                self.fast_lane.add(sub)
                self.get_logger().info(f'forwarding {topic} (a client subscribed)')
            elif count == 0 and topic in self._subs:
                self._unsubscribe(topic)
                self.get_logger().info(f'stopped forwarding {topic} (no client subscribes)')
        refused = self.view.events.refused
        while refused:
            channel_id = refused.popleft()
            topic = next((t for t, (_, _, c) in self._channels.items()
                          if c.id() == channel_id), None)
            if topic is not None:
                self._readvertise(topic)

    def _unsubscribe(self, topic: str) -> None:
        sub = self._subs.pop(topic)
        self.fast_lane.remove(sub)
        self.destroy_subscription(sub)

    def _readvertise(self, topic: str) -> None:
        """Close ``topic``'s channel and advertise it again (a new id)."""
        msg_type, type_name, channel = self._channels[topic]
        old_id = channel.id()
        if topic in self._subs:
            self._unsubscribe(topic)
        self._watching[topic] = 0
        channel.close()  # (first: the SDK keeps one channel per topic)
        self._channels[topic] = (msg_type, type_name, self.view.advertise(topic, type_name))
        self.readvertised += 1
        self.get_logger().warning(
            f'a client was refused channel {old_id} ({topic}) by foxglove-sdk: advertised '
            f'again as channel {self._channels[topic][2].id()}')

    def _callback(self, topic: str, channel) -> Callable[[bytes], None]:
        """Return the hot path of one topic: count, and log the bytes if anyone listens."""
        received, forwarded = self.received, self.forwarded
        has_sinks, log, time_ns = channel.has_sinks, channel.log, time.time_ns

        def on_message(data: bytes) -> None:
            received[topic] += 1
            if has_sinks():
                log(data, log_time=time_ns())
                forwarded[topic] += 1
        return on_message

    def counters(self) -> Dict[str, object]:
        """Return the node's counters (also published on ``/diagnostics``)."""
        events = self.view.events
        with events.mutex:
            return {'url': self.url, 'clients': len(events.clients),
                    'connections': events.connections, 'channels': len(self._channels),
                    'forwarding': len(self._subs),
                    'received': sum(self.received.values()),
                    'forwarded': sum(self.forwarded.values()),
                    'slow_client_events': events.slow_client_events,
                    'readvertised': self.readvertised,
                    'slow_clients': ' '.join(events.slow_clients)}

    def publish_diagnostics(self) -> None:
        """Publish the counters on ``/diagnostics``."""
        values = self.counters()
        slow = values['slow_client_events']
        level, message = ((WARN, f'{slow} slow-client report(s)') if slow
                          else (OK, f'{values["clients"]} client(s)'))
        self._diag.publish(diagnostics_message(self, level, message, values))

    def close(self) -> None:
        """Stop the server; print the counters (one line) to the log."""
        for timer in (self._discovery_timer, self._diag_timer, self._follow_timer):
            timer.cancel()
        values = self.counters()
        self.get_logger().info('final counts: ' + ', '.join(
            f'{k} {v}' for k, v in values.items() if k not in ('url', 'slow_clients')))
        self.view.close()


def main(args: Optional[List[str]] = None) -> int:
    """Run the ``live`` node until SIGINT/SIGTERM."""
    return run_node(LiveNode, args)


if __name__ == '__main__':
    sys.exit(main())
