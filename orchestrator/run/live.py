"""`cosim run --live`: the running co-simulation served over the Foxglove WebSocket protocol.

The launcher subscribes to cosim/<run>/** like the recorder does and hands
every sample to a foxglove-sdk WebSocket server on localhost, one channel per
topic with the trace's JSON schema, so Foxglove (Open connection > Foxglove
WebSocket > ws://localhost:PORT) shows the run as it happens, on the trace's
timeline (log time = simulated time) and with the trace's viewer channels
(`viz/scene`, `viz/tf`, `viz/log`: `orchestrator.trace.viewer`). The Zenoh
callback only queues the sample; a thread of our own talks to foxglove.
"""

from __future__ import annotations

import json
import queue
import secrets
import threading
from typing import Any

import zenoh

from orchestrator.bus.codec import decode, encode
from orchestrator.bus.mailbox import is_wake_key
from orchestrator.bus.session import free_loopback_port
from orchestrator.bus.topics import Topics, is_viewer_topic, topic_kind
from orchestrator.bus.truths import expand_truths
from orchestrator.run.live_relay import SubprotocolRelay
from orchestrator.run.private_net import PrivateLoopback
from orchestrator.scenario import Scenario
from orchestrator.trace.contract import SCHEMAS, foxglove_schema
from orchestrator.trace.viewer import FOXGLOVE_SCHEMAS, LOG, ViewerChannels
from orchestrator.trace.writer import SimulatedTime

DEFAULT_LIVE_PORT = 8765
KEPT_LOG_LINES = 1000  # the Log panel's lines kept for a viewer that connects late (the first ones)
REPLAY = ("", b"")  # queued by a viewer's subscription to viz/log: send it the lines so far


class _LogSubscribers:
    """foxglove-sdk's ServerListener: who watches viz/log. The protocol has no history, so a
    viewer that connects after step 0 would never see the run's start line: the first
    subscriber gets the lines so far (only when no other viewer watches, who has them)."""

    def __init__(self, topic: str, put: Any) -> None:
        self.topic, self.put, self.clients = topic, put, set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == self.topic:
            self.clients.add(client.id)
            if len(self.clients) == 1:
                self.put(REPLAY)  # never block in the SDK's thread: the forwarder sends them

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == self.topic:
            self.clients.discard(client.id)


class LiveView:
    def __init__(self, session: zenoh.Session, scenario: Scenario, topics: Topics,
                 port: int = DEFAULT_LIVE_PORT) -> None:
        import foxglove  # optional dependency: only --live needs it

        self._foxglove = foxglove
        self._queue: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        put = self._queue.put
        self._log_lines: list[tuple[dict[str, Any], int]] = []
        # the SDK's server on a private port, on a loopback of this process alone where the kernel
        # allows (private_net.py); the user's port is the relay's, which checks the run's token
        # (live_relay.py says why)
        self.loopback = PrivateLoopback()
        self.server = self.loopback.call(lambda: foxglove.start_server(
            name=f"cosim {topics.run_id}", host="127.0.0.1", port=free_loopback_port(),
            server_listener=_LogSubscribers(topics.viewer(LOG), put)))
        self.token = secrets.token_urlsafe(24)
        try:
            self.relay = SubprotocolRelay("127.0.0.1", port, self.server.port, self.token,
                                          dial=self.loopback.dial)
        except OSError:
            self.server.stop()
            raise
        self.port = self.relay.port
        self.url = f"ws://127.0.0.1:{self.port}/?token={self.token}"
        self._channels: dict[str, Any] = {}
        self.topics = topics
        self.timeline = SimulatedTime(scenario)
        self.viewer = ViewerChannels(scenario, topics.run_id)
        # the Log panel's first line, as a trace's: which run, in which mode, for how long
        for line in self.viewer.started({"run_id": topics.run_id, "mode": "distributed"}, 0):
            self._log_viewer(*line)

        def on_sample(sample: zenoh.Sample) -> None:
            put((str(sample.key_expr), sample.payload.to_bytes()))

        self._subscriber = session.declare_subscriber(topics.all, on_sample)
        self._thread = threading.Thread(target=self._forward, name="cosim-live", daemon=True)
        self._thread.start()

    def _channel(self, topic: str, well_known: str | None = None) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            kind = topic_kind(topic)
            schema = None
            if kind is not None or well_known is not None:
                name, body = SCHEMAS[kind] if kind is not None else (well_known, foxglove_schema(well_known))
                schema = self._foxglove.Schema(name=name, encoding="jsonschema",
                                               data=json.dumps(body).encode())
            channel = self._foxglove.Channel(topic, schema=schema, message_encoding="json")
            self._channels[topic] = channel
        return channel

    def _forward(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, payload = item
            if item == REPLAY:
                channel = self._channel(self.topics.viewer(LOG), FOXGLOVE_SCHEMAS[LOG])
                for message, ns in self._log_lines:
                    channel.log(encode(message), log_time=ns)
                continue
            if is_viewer_topic(topic) or is_wake_key(topic):
                continue  # the viewer's channels are ours; a wake-up is the recorder's own
            decoded = decode(payload)
            truths = expand_truths(self.topics, decoded) if topic == self.topics.plant_truths else None
            for record, body, message in truths or [(topic, payload, decoded)]:
                ns = self.timeline.of(message)
                self._channel(record).log(body, log_time=ns)
                for name, derived, at in self.viewer.on_message(record, message, ns) if message else []:
                    self._log_viewer(name, derived, at)
        for name, derived, at in self.viewer.flush():
            self._log_viewer(name, derived, at)

    def _log_viewer(self, name: str, message: dict[str, Any], ns: int) -> None:
        if name == LOG and len(self._log_lines) < KEPT_LOG_LINES:
            self._log_lines.append((message, ns))
        self._channel(self.topics.viewer(name), FOXGLOVE_SCHEMAS[name]).log(encode(message), log_time=ns)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        self.relay.close()
        self.server.stop()
        self.loopback.close()
