"""What the router's logins and rules cost per message: a 2-process ping-pong, with and without.

    .venv/bin/python scripts/bench_access.py [--rounds 3] [--samples 2000]

The router runs in this process; "agent-1" (this process) puts a state on
``cosim/b/agent/1/state``, "agent-2" (a child process) answers on
``cosim/b/agent/2/state``: one round trip is two messages, each through the
router's rules twice (in from its sender, out to its receiver). Each round
runs both arms, in turn; the figures are round-trip medians and 99th
percentiles per arm. Quoted in docs/BENCHMARKS.md, "Levers".
"""

from __future__ import annotations

import argparse
import json
import queue
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bus.access import new_passwords  # noqa: E402
from orchestrator.bus.session import free_loopback_port, open_router, open_session  # noqa: E402

PING, PONG = "cosim/b/agent/1/state", "cosim/b/agent/2/state"
PAYLOAD = b'{"step":0,"t":0.0,"q":0.1234567890123,"qd":-0.987654321098}'


def pong(endpoint: str, with_login: bool) -> None:
    password = sys.stdin.readline().strip()
    session = open_session(endpoint, login=("agent-2", password) if with_login else None)
    publisher = session.declare_publisher(PONG)
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    session.declare_subscriber(PING, lambda s: inbox.put(s.payload.to_bytes()))
    print("ready", flush=True)
    while (payload := inbox.get()) != b"stop":
        publisher.put(payload)
    session.close()


def one_arm(with_rules: bool, samples: int) -> dict[str, float]:
    passwords = new_passwords(["agent-1", "agent-2"])
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint, users=passwords if with_rules else None, run_id="b")
    child = subprocess.Popen([sys.executable, __file__, "pong", endpoint, str(with_rules)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdin is not None and child.stdout is not None
    child.stdin.write(passwords["agent-2"] + "\n")
    child.stdin.close()
    session = open_session(endpoint, login=("agent-1", passwords["agent-1"]) if with_rules else None)
    replies: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    session.declare_subscriber(PONG, lambda s: replies.put(s.payload.to_bytes()))
    publisher = session.declare_publisher(PING)
    child.stdout.readline()
    time.sleep(0.5)
    rtts = []
    for i in range(samples + 100):
        started = time.perf_counter()
        publisher.put(PAYLOAD)
        replies.get(timeout=10.0)
        if i >= 100:  # warm-up
            rtts.append(time.perf_counter() - started)
    publisher.put(b"stop")
    child.wait(timeout=10)
    session.close()
    router.close()
    rtts.sort()
    return {"p50_us": 1e6 * rtts[len(rtts) // 2], "p99_us": 1e6 * rtts[int(0.99 * len(rtts))]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    for r in range(args.rounds):
        for with_rules in (True, False):
            figures = one_arm(with_rules, args.samples)
            print(json.dumps({"round": r, "logins_and_rules": with_rules, **figures}), flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == ["pong"]:
        pong(sys.argv[2], sys.argv[3] == "True")
    else:
        main()
