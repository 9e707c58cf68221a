"""`cosim run --live`: the running co-simulation served over the Foxglove WebSocket protocol.

The launcher subscribes to cosim/<run>/** like the recorder does and hands
every sample to a foxglove-sdk WebSocket server on localhost, one channel per
topic with the trace's JSON schema, so Foxglove (Open connection > Foxglove
WebSocket > ws://localhost:PORT) shows the run as it happens. The Zenoh
callback only queues the sample; a thread of our own talks to foxglove.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from typing import Any

import zenoh

from orchestrator.bus.topics import Topics, topic_kind
from orchestrator.trace.contract import SCHEMAS

DEFAULT_LIVE_PORT = 8765


class LiveView:
    def __init__(self, session: zenoh.Session, topics: Topics, port: int = DEFAULT_LIVE_PORT) -> None:
        import foxglove  # optional dependency: only --live needs it

        self._foxglove = foxglove
        self.server = foxglove.start_server(name=f"cosim {topics.run_id}", host="127.0.0.1", port=port)
        self.port = self.server.port
        self._channels: dict[str, Any] = {}
        self._queue: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        put = self._queue.put

        def on_sample(sample: zenoh.Sample) -> None:
            put((str(sample.key_expr), sample.payload.to_bytes()))

        self._subscriber = session.declare_subscriber(topics.all, on_sample)
        self._thread = threading.Thread(target=self._forward, name="cosim-live", daemon=True)
        self._thread.start()

    def _channel(self, topic: str) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            kind = topic_kind(topic)
            schema = None
            if kind is not None:
                name, body = SCHEMAS[kind]
                schema = self._foxglove.Schema(name=name, encoding="jsonschema",
                                               data=json.dumps(body).encode())
            channel = self._foxglove.Channel(topic, schema=schema, message_encoding="json")
            self._channels[topic] = channel
        return channel

    def _forward(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, payload = item
            self._channel(topic).log(payload, log_time=time.time_ns())

    def close(self) -> None:
        self._subscriber.undeclare()
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        self.server.stop()
