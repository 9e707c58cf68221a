"""`cosim run --live`: a WebSocket client receives the running co-simulation (Foxglove protocol)."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from orchestrator.bus.session import free_loopback_port
from tests.helpers.cosim import REPO

websockets_sync = pytest.importorskip("websockets.sync.client")
# foxglove-sdk 0.30 speaks foxglove.sdk.v1; the older name is offered too
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
pytest.importorskip("foxglove")


def start_live_run(tmp_path: Path, port: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", "20", "--live",
         "--live-port", str(port), "--out", str(tmp_path / "run")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def live_url(run: subprocess.Popen[str]) -> str:
    """The URL `cosim run --live` prints for its user (with the token that is its login)."""
    url: str | None = getattr(run, "live_url", None)
    while url is None:
        assert run.stderr is not None
        line = run.stderr.readline()
        if not line:
            raise AssertionError(f"cosim run exited {run.wait()} before its live view came up")
        if line.startswith("live view: Foxglove WebSocket on "):
            url = line.split(" on ", 1)[1].split()[0]
            run.live_url = url  # type: ignore[attr-defined]
    return url


def connect(run: subprocess.Popen[str], port: int, subprotocols: list[str]) -> Any:
    deadline = time.monotonic() + 60
    url = live_url(run)
    assert url.startswith(f"ws://127.0.0.1:{port}"), url
    while True:
        try:
            return websockets_sync.connect(url, subprotocols=subprotocols, open_timeout=2)
        except OSError:
            if run.poll() is not None:
                raise AssertionError(f"cosim run exited {run.returncode}: "
                                     f"{run.stderr.read()[-2000:]}") from None
            assert time.monotonic() < deadline, "live view never came up"
            time.sleep(0.3)


def channels_until(ws: Any, topics: set[str]) -> dict[str, dict[str, Any]]:
    """The channels advertised until every one of ``topics`` is, by topic."""
    channels: dict[str, dict[str, Any]] = {}
    while not topics <= set(channels):
        frame = ws.recv(timeout=60)
        if isinstance(frame, str):
            message = json.loads(frame)
            if message.get("op") == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
    return channels


def receive(ws: Any, channel_id: int, n: int) -> list[dict[str, Any]]:
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel_id}]}))
    received = []
    while len(received) < n:
        frame = ws.recv(timeout=60)
        if isinstance(frame, bytes) and frame[0] == 0x01:  # MessageData
            subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
            assert subscription == 7
            received.append(json.loads(frame[13:]))
    return received


def test_live_view_streams_plant_states(tmp_path: Path, fmus: Path) -> None:
    port = free_loopback_port()
    run = start_live_run(tmp_path, port)
    try:
        with connect(run, port, SUBPROTOCOLS) as ws:
            state_topic = "cosim/default/plant/1/state"
            channels = channels_until(ws, {state_topic})
            received = receive(ws, channels[state_topic]["id"], 20)
        steps = [m["step"] for m in received]
        assert all({"step", "t", "q", "qd"} <= set(m) for m in received)
        assert steps == sorted(steps) and len(set(steps)) == len(steps)
    finally:
        run.terminate()
        run.wait(timeout=60)


def port_in_time_wait() -> int:
    """A loopback port whose last connection is in TIME_WAIT: its listener closed it first, as the
    live view of an earlier run does when it stops. That listener set SO_REUSEADDR, as the live
    view's does (Linux lets a port in TIME_WAIT be bound again only if both sockets set it)."""
    with socket.socket() as server:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        client = socket.create_connection(("127.0.0.1", port))
        accepted, _ = server.accept()
        accepted.close()
        time.sleep(0.05)
        client.close()
    return int(port)


def test_live_view_takes_a_port_in_time_wait_and_speaks_both_subprotocols(tmp_path: Path,
                                                                          fmus: Path) -> None:
    port = port_in_time_wait()
    run = start_live_run(tmp_path, port)
    try:
        scene, tf = "cosim/default/viz/scene", "cosim/default/viz/tf"
        # the older name alone (older Foxglove and Lichtblick releases), then the newer alone
        with connect(run, port, ["foxglove.websocket.v1"]) as ws:
            assert ws.subprotocol == "foxglove.websocket.v1"
            channels = channels_until(ws, {scene, tf})
            assert channels[scene]["schemaName"] == "foxglove.SceneUpdate"
            assert channels[tf]["schemaName"] == "foxglove.FrameTransforms"
            updates = receive(ws, channels[scene]["id"], 2)
        assert {e["id"] for e in updates[0]["entities"]} >= {"leader", "arm_1", "graph"}
        with connect(run, port, ["foxglove.sdk.v1"]) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            channels_until(ws, {scene})
    finally:
        run.terminate()
        run.wait(timeout=60)
