"""Does a session on Zenoh's lowlatency transport link to one on the default transport?

The peer mesh's sessions ask for lowlatency (orchestrator/bus/session.py); the router, and any
participant somebody else wrote, do not. Zenoh settles it per link, at the link's handshake: the
transport is lowlatency only if both ends ask for it. This checks that every mix links and
delivers, through a router on a Unix socket:

    python scripts/lowlatency_mix.py

prints, for each mix, how many of 5 puts arrived (5 of 5 with zenoh 1.10.2, 2026-12-24).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import zenoh

PUTS = 5


def config(mode: str, lowlatency: bool, listen: str | None = None,
           connect: str | None = None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    c.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    if lowlatency:
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")  # lowlatency requires it
    return c


def delivered(router_lowlatency: bool, publisher_lowlatency: bool, folder: Path) -> int:
    endpoint = f"unixsock-stream/{folder / f'r{int(router_lowlatency)}{int(publisher_lowlatency)}.sock'}"
    router = zenoh.open(config("router", router_lowlatency, listen=endpoint))
    publisher = zenoh.open(config("client", publisher_lowlatency, connect=endpoint))
    subscriber = zenoh.open(config("client", False, connect=endpoint))
    got: list[bytes] = []
    sub = subscriber.declare_subscriber("mix/x", lambda sample: got.append(sample.payload.to_bytes()))
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:  # until the subscription has reached the router
        publisher.put("mix/x", b"probe")
        time.sleep(0.05)
    got.clear()
    for _ in range(PUTS):
        publisher.put("mix/x", b"hi")
    deadline = time.monotonic() + 10
    while len(got) < PUTS and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    for session in (publisher, subscriber, router):
        session.close()
    return len(got)


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="lowlatency-mix-") as folder:
        for router_lowlatency, publisher_lowlatency in [(True, False), (False, True), (True, True)]:
            n = delivered(router_lowlatency, publisher_lowlatency, Path(folder))
            print(f"router lowlatency {router_lowlatency}, publisher lowlatency "
                  f"{publisher_lowlatency}: {n} of {PUTS} arrived")


if __name__ == "__main__":
    main()
