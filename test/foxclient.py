"""An independent Foxglove WebSocket client for the live-view tests.

Shares no code with the package: the WebSocket is ``websockets``', the protocol (serverInfo,
advertise, subscribe, binary message data: opcode 1, subscription id u32, receive time u64,
payload) is read here from the Foxglove WebSocket protocol specification, and the CDR payloads
are decoded by ``mcap_ros2``'s decoder from the schema text the server advertised.
"""

import json
import socket
import struct
import threading
import time
from collections import defaultdict
from typing import Dict, List, Optional, Sequence, Tuple

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

#: Subprotocols offered, as Foxglove does (the SDK speaks ``foxglove.sdk.v1``).
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
_DATA = struct.Struct('<BIQ')


class FoxgloveClient:
    """Connects, subscribes to ``topics`` as they are advertised, and collects their messages.

    Args:
        url: ``ws://host:port``.
        topics: Topics to subscribe (``None``: every advertised topic).
        timeout: How long to retry the connection [s] (the server may still be starting).
        slow: A small receive window, for a client that :meth:`pause` stops reading (the
            socket fills, and the server's buffer for this client too; :meth:`resume` reads
            on). It reads until paused: a subscription the server refused and advertised
            again is followed (a client paused as soon as it had subscribed missed the new
            advertisement: CI40, 2026-12-25).
    """

    def __init__(self, url: str, topics: Optional[Sequence[str]], timeout: float = 60.0,
                 slow: bool = False) -> None:
        from websockets.sync.client import connect
        end = time.monotonic() + timeout
        while True:
            try:
                sock = None
                if slow:  # a small receive window: the server's buffer fills in seconds
                    host, port = url.split('//', 1)[1].rsplit(':', 1)
                    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                    sock.settimeout(5)
                    sock.connect((host, int(port)))
                    sock.settimeout(None)
                self.ws = connect(url, sock=sock, subprotocols=SUBPROTOCOLS,
                                  compression=None, max_size=None, max_queue=4,
                                  open_timeout=5, legacy=True)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > end:
                    raise
                time.sleep(0.1)
        self.topics = None if topics is None else set(topics)
        self.local = self.ws.local_address  # (host, port): the server logs this address
        self.server_info: dict = {}
        self.channels: Dict[int, dict] = {}
        self.subscribed: Dict[int, dict] = {}  # subscription id -> channel
        self.messages: Dict[str, List[Tuple[int, bytes]]] = defaultdict(list)
        self.lock = threading.Lock()
        self.closed = threading.Event()
        self.running = threading.Event()
        self.paused = False
        self.running.set()
        self._next_id = 1
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            while True:
                if self.paused:
                    self.running.wait()
                frame = self.ws.recv()
                if isinstance(frame, str):
                    self._on_text(json.loads(frame))
                elif frame[0] == 1:
                    _, sub, log_time = _DATA.unpack_from(frame)
                    channel = self.subscribed.get(sub)
                    if channel is not None:
                        with self.lock:
                            self.messages[channel['topic']].append(
                                (log_time, bytes(frame[_DATA.size:])))
        except Exception:  # noqa: BLE001  (closed by the server or by close())
            pass
        finally:
            self.closed.set()

    def _on_text(self, msg: dict) -> None:
        if msg.get('op') == 'serverInfo':
            self.server_info = msg
        elif msg.get('op') == 'advertise':
            subs = []
            for channel in msg['channels']:
                self.channels[channel['id']] = channel
                if self.topics is None or channel['topic'] in self.topics:
                    sub = self._next_id
                    self._next_id += 1
                    self.subscribed[sub] = channel
                    subs.append({'id': sub, 'channelId': channel['id']})
            if subs:
                self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        elif msg.get('op') == 'unadvertise':  # (a channel advertised again: see the node)
            gone = set(msg['channelIds'])
            for channel_id in gone:
                self.channels.pop(channel_id, None)
            for sub, channel in list(self.subscribed.items()):
                if channel['id'] in gone:
                    del self.subscribed[sub]

    def _all_subscribed(self) -> bool:
        topics = {c['topic'] for c in self.subscribed.values()}
        return self.topics is not None and self.topics <= topics

    def pause(self) -> None:
        """Stop reading (after the frame being received)."""
        self.running.clear()
        self.paused = True

    def resume(self) -> None:
        """Read on (after :meth:`pause`)."""
        self.paused = False
        self.running.set()

    def count(self, topic: str) -> int:
        """Return the messages of ``topic`` received so far."""
        with self.lock:
            return len(self.messages[topic])

    def wait_for(self, topic: str, count: int, timeout: float) -> bool:
        """Wait until ``count`` messages of ``topic`` arrived."""
        end = time.monotonic() + timeout
        while self.count(topic) < count:
            if time.monotonic() > end or self.closed.is_set():
                return self.count(topic) >= count
            time.sleep(0.02)
        return True

    def advertised(self) -> Dict[str, dict]:
        """Return ``{topic: channel}`` of the advertised channels."""
        return {c['topic']: c for c in self.channels.values()}

    def decode(self, topic: str) -> List[Tuple[bytes, object]]:
        """Return ``(payload, message)`` of every message of ``topic``, decoded with
        mcap_ros2's decoder from the advertised schema."""
        channel = self.advertised()[topic]
        assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
        decoder = DecoderFactory().decoder_for('cdr', Schema(
            id=1, name=channel['schemaName'], encoding='ros2msg',
            data=channel['schema'].encode()))
        with self.lock:
            payloads = [p for _, p in self.messages[topic]]
        return [(p, decoder(p)) for p in payloads]

    def close(self) -> None:
        """Close the connection and stop reading."""
        self.running.set()
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001
            pass
        self.thread.join(5.0)
