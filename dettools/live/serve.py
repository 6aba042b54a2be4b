"""The live view: every message `det live` writes, also published to Foxglove through the
Foxglove SDK's WebSocket server (open ws://HOST:PORT in the app), in the log's own schemas.

Channel.log never waits for a viewer: the SDK queues each client's messages on its own
(BACKLOG messages at most; a client that reads slower loses the oldest) and sends from its own
threads, so a slow or vanished viewer cannot stall the recording. A viewer that connects
mid-session gets the channels and what follows. The SDK does not report what it dropped for a
client, so /live/stats counts the viewers subscribed, not their drops (docs/live.md).
"""

from __future__ import annotations

from dettools.errors import ConfigError

BACKLOG = 1024  # messages queued per client (about a second of every channel at 720p 30 FPS)


def parse_address(spec: str) -> tuple[str, int]:
    """(host, port) of [HOST:]PORT; ConfigError if malformed."""
    host, _, port = spec.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not 0 <= p <= 65535:
        raise ConfigError("serve", "[HOST:]PORT with PORT in [0, 65535]", spec)
    return host or "127.0.0.1", p


class Viewer:
    """The Foxglove WebSocket server of one live session; publish() each message, close() at the end."""

    def __init__(self, address: str, name: str = "dettools live"):
        import foxglove

        host, port = parse_address(address)
        self._fg = foxglove
        self._clients: dict[int, set] = {}
        viewer = self

        class _Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel):
                viewer._clients.setdefault(client.id, set()).add(channel.topic)

            def on_unsubscribe(self, client, channel):
                viewer._clients.get(client.id, set()).discard(channel.topic)
                if not viewer._clients.get(client.id):
                    viewer._clients.pop(client.id, None)

        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, server_listener=_Listener(), message_backlog_size=BACKLOG)
        except Exception as e:  # the SDK raises its own error types for a port in use or a bad host
            raise ConfigError("serve", f"an address the server can listen on ({e})", address) from None
        self.port = self.server.port
        self._channels: dict[str, object] = {}

    @property
    def viewers(self) -> int:
        return len(self._clients)

    def publish(self, topic: str, schema_name: str, data: bytes, log_time: int) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            from dettools.log.writer import schema_spec

            spec = schema_spec(schema_name)
            schema = self._fg.Schema(name=spec.name, encoding=spec.encoding, data=spec.data)
            ch = self._channels[topic] = self._fg.Channel(topic, schema=schema, message_encoding=spec.message_encoding)
        ch.log(data, log_time=log_time)

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self.server.stop()


def watch(port: int, on_message, stop, host: str = "127.0.0.1") -> None:
    """A Foxglove WebSocket client for checks (tests, benchmarks): connect to a Viewer at
    host:port (retrying while it starts), subscribe to every channel it advertises, and call
    on_message(topic, payload) for each message, until `stop` (a threading or multiprocessing
    Event) is set or the server closes. Needs `websockets` (the test extra)."""
    import json
    import time

    from websockets.sync.client import connect

    for _ in range(400):
        try:
            ws = connect(f"ws://{host}:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=2)
            break
        except Exception:  # refused while the server starts, or a handshake it cut short (websockets' InvalidHandshake): again
            time.sleep(0.05)
    else:
        return
    with ws:
        topics, sub = {}, 0
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # the server closed at the session's end
                return
            if isinstance(msg, str):
                m = json.loads(msg)
                for ch in m.get("channels", []) if m.get("op") == "advertise" else []:
                    sub += 1
                    topics[sub] = ch["topic"]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
            elif msg[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                on_message(topics.get(int.from_bytes(msg[1:5], "little")), msg[13:])
