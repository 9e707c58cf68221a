"""`cosim run --live`: a WebSocket client receives the running co-simulation (Foxglove protocol)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from tests.helpers.cosim import REPO

websockets_sync = pytest.importorskip("websockets.sync.client")
# foxglove-sdk 0.30 speaks foxglove.sdk.v1; the older name is offered too
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
pytest.importorskip("foxglove")


def test_live_view_streams_plant_states(tmp_path: Path, fmus: Path) -> None:
    port = free_loopback_port()
    run = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", "20", "--live",
         "--live-port", str(port), "--out", str(tmp_path / "run")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS,
                                             open_timeout=2)
                break
            except OSError:
                assert time.monotonic() < deadline, "live view never came up"
                time.sleep(0.3)
        with ws:
            channels: dict[str, int] = {}
            state_topic = "cosim/default/plant/1/state"
            while state_topic not in channels:
                frame = ws.recv(timeout=30)
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message.get("op") == "advertise":
                        channels.update({c["topic"]: c["id"] for c in message["channels"]})
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": 7, "channelId": channels[state_topic]}]}))
            received = []
            while len(received) < 20:
                frame = ws.recv(timeout=30)
                if isinstance(frame, bytes) and frame[0] == 0x01:  # MessageData
                    subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
                    assert subscription == 7
                    received.append(json.loads(frame[13:]))
        steps = [m["step"] for m in received]
        assert all({"step", "t", "q", "qd"} <= set(m) for m in received)
        assert steps == sorted(steps) and len(set(steps)) == len(steps)
    finally:
        run.terminate()
        run.wait(timeout=60)
