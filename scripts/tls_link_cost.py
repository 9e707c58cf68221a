"""What mutual TLS costs on a direct link between two peers (docs/BENCHMARKS.md, "The peer mesh
and identity"): a ping-pong of 200-byte messages over one Unix socket, TCP or mutual-TLS link on
loopback, the three in turn for each round; the dialling side's CPU per round trip and the
round trip's median.

    .venv/bin/python scripts/tls_link_cost.py [--rounds 3] [--trips 4000]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bus.policy import TlsFiles  # noqa: E402
from orchestrator.bus.session import free_loopback_port, tls_config  # noqa: E402
from tests.helpers.certs import make_ca, make_host_cert  # noqa: E402

PAYLOAD = b"x" * 200
WARM_TRIPS = 200


def _session(name: str, endpoint: str, certs: Path | None) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints" if name == "echo" else "connect/endpoints", json.dumps([endpoint]))
    if certs is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls_config(TlsFiles(
            ca=certs / "ca.pem", cert=certs / f"{name}.pem", key=certs / f"{name}.key"))))
    return zenoh.open(config)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def role(name: str, endpoint: str, certs: Path | None, trips: int) -> None:
    """``echo`` listens and answers every message; ``ping`` dials, times and prints one JSON line."""
    session = _session(name, endpoint, certs)
    mine, theirs = ("pp/echo", "pp/ping") if name == "echo" else ("pp/ping", "pp/echo")
    inbox = session.declare_subscriber(theirs, zenoh.handlers.FifoChannel(1024))
    out = session.declare_publisher(mine, congestion_control=zenoh.CongestionControl.BLOCK)
    if name == "echo":
        token = session.liveliness().declare_token("pp/alive")
        while inbox.recv().payload.to_bytes() != b"q":
            out.put(PAYLOAD)
        token.undeclare()
    else:
        while not list(session.liveliness().get("pp/alive", timeout=1.0)):
            time.sleep(0.1)
        for _ in range(WARM_TRIPS):
            out.put(PAYLOAD)
            inbox.recv()
        rtts, cpu = [], _cpu_s()
        for _ in range(trips):
            start = time.perf_counter()
            out.put(PAYLOAD)
            inbox.recv()
            rtts.append(time.perf_counter() - start)
        cpu = _cpu_s() - cpu
        out.put(b"q")
        print(json.dumps({"p50_us": sorted(rtts)[trips // 2] * 1e6, "cpu_us": cpu / trips * 1e6}))
    session.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--trips", type=int, default=4000)
    parser.add_argument("--role", choices=["echo", "ping"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--certs", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        role(args.role, args.endpoint, args.certs, args.trips)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp)
        ca = make_ca(certs)
        for name in ("echo", "ping"):
            make_host_cert(ca, certs, name, ["127.0.0.1"], ["localhost"])
        print("round  link  round trip p50 [µs]  CPU of the dialling side per round trip [µs]")
        for number in range(1, args.rounds + 1):
            for link in ("unix", "tcp", "tls"):
                port = free_loopback_port()
                endpoint = {"unix": f"unixsock-stream/{tmp}/echo-{number}.sock",
                            "tcp": f"tcp/127.0.0.1:{port}", "tls": f"tls/127.0.0.1:{port}"}[link]
                extra = ["--certs", str(certs)] if link == "tls" else []
                base = [sys.executable, __file__, "--endpoint", endpoint, "--trips", str(args.trips), *extra]
                echo = subprocess.Popen([*base, "--role", "echo"])
                ping = subprocess.run([*base, "--role", "ping"], capture_output=True, text=True, timeout=300)
                echo.wait(timeout=60)
                figures = json.loads(ping.stdout.strip().splitlines()[-1])
                print(f"{number:5}  {link:4}  {figures['p50_us']:19.1f}  {figures['cpu_us']:10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
