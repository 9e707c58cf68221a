"""The 3-hop relay of `cosim bench` (bus floor): `source` sends, two `relay`s pass it on."""

from __future__ import annotations

import json
import sys
import time

from orchestrator.bus.mailbox import Inbox, Outbox
from orchestrator.bus.session import open_session


def relay(endpoint: str, listen: str, forward: str, express: bool = False) -> None:
    session = open_session(endpoint)
    inbox, outbox = Inbox(session), Outbox(session, express=express)
    inbox.subscribe(f"cosim-bench/{listen}", hot=True)
    token = session.liveliness().declare_token(f"cosim-bench-alive/{listen}")
    try:
        while (received := inbox.get(timeout=30.0)) is not None:
            outbox.put(f"cosim-bench/{forward}", received.payload)
    finally:
        token.undeclare()
        inbox.close()
        outbox.close()
        session.close()


def source(endpoint: str, listen: str, forward: str, samples: int, express: bool = False) -> None:
    session = open_session(endpoint)
    inbox, outbox = Inbox(session), Outbox(session, express=express)
    inbox.subscribe(f"cosim-bench/{listen}", hot=True)
    inbox.watch_liveliness("cosim-bench-alive/*")
    relays: set[str] = set()
    while len(relays) < 2:  # both relays subscribed
        received = inbox.get(timeout=30.0)
        if received is None:
            raise SystemExit("relays did not start")
        relays.add(received.key)
    time.sleep(0.5)  # let the peers' direct links settle
    payload = b'{"step":0,"t":0.0,"q":0.1234567890123,"qd":-0.987654321098}'
    rtts = []
    for i in range(samples + 100):
        started = time.perf_counter()
        outbox.put(f"cosim-bench/{forward}", payload)
        while True:
            received = inbox.get(timeout=10.0)
            if received is None:
                raise SystemExit("relay lost a message")
            if received.alive is None:
                break
        if i >= 100:  # warm-up
            rtts.append(time.perf_counter() - started)
    rtts.sort()
    print(json.dumps({"p50_us": 1e6 * rtts[len(rtts) // 2], "p99_us": 1e6 * rtts[int(0.99 * len(rtts))],
                      "samples": len(rtts)}))
    inbox.close()
    outbox.close()
    session.close()


if __name__ == "__main__":
    role, endpoint, listen, forward = sys.argv[1:5]
    express = "--express" in sys.argv
    if role == "relay":
        relay(endpoint, listen, forward, express)
    else:
        source(endpoint, listen, forward, int(sys.argv[5]), express)
