"""A leader written from docs/WIRE.md alone: plain zenoh-python and the wire's JSON Schemas.

It imports nothing of the project (a lint rule in pyproject.toml enforces it): it is the
proof that the spec is enough to write a participant. Run it as the run's leader, in place
of `cosim leader`:

    python tests/conformance/conformance_leader.py --endpoint tcp/127.0.0.1:7447 --run-id r1 \\
        --password-file creds/leader.password --schemas orchestrator/bus/wire

What it does, in the order of WIRE.md §4 (the lifecycle):
1. log in as `leader` (Zenoh usrpwd) as a client of the router;
2. subscribe to the clock and to the orchestrator's events, watch the liveliness tokens,
   subscribe to the orchestrator's hellos, then declare its own token with a fresh nonce;
3. once a hello of the orchestrator carried the scenario (and its digest checks out), say
   hello every 50 ms with that digest (the leader adopts the orchestrator's scenario and
   reads its leader settings and period from it), until the orchestrator says go;
4. at each clock tick k, publish x_0(t_k) and advance the generator over [t_k, t_k + h]
   (WIRE.md §6: the generator as it must be computed);
5. at the end event, publish its counts and wait for the recorder's receipt.
Every message it sends is checked against its schema first.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from wire_kit import (  # beside this file, written from WIRE.md §1-§4 too
    WIRE_VERSION,
    Ended,
    Schemas,
    WireClient,
)

NAME = "leader"


# ------------------------------------------------------------ the generator (WIRE.md §6)

def reference(leader: dict[str, Any], t: float) -> tuple[float, float, float]:
    """rho(t), rho'(t), rho''(t) of the scenario's leader.signal (only "sine" here)."""
    if leader["signal"] != "sine":
        raise SystemExit(f"conformance leader: signal {leader['signal']!r} is not written here")
    a, beta = leader["amplitude"], leader["beta"]
    s, c = math.sin(beta * t), math.cos(beta * t)
    return a * s, a * beta * c, -a * beta * beta * s


def leader_input(p: dict[str, Any], q: float, qd: float, rho: tuple[float, float, float]) -> float:
    r, dr, ddr = rho
    return -(p["K1"] * (q - r) + p["K2"] * (qd - dr)) + p["d0"] * qd + p["k0"] * q + p["m0"] * ddr


def derivative(p: dict[str, Any], t: float, q: float, qd: float) -> tuple[float, float]:
    u0 = leader_input(p, q, qd, reference(p, t))
    return qd, (u0 - p["d0"] * qd - p["k0"] * q) / p["m0"]


def rk4(p: dict[str, Any], t: float, h: float, q: float, qd: float) -> tuple[float, float]:
    k1 = derivative(p, t, q, qd)
    k2 = derivative(p, t + h / 2, q + h / 2 * k1[0], qd + h / 2 * k1[1])
    k3 = derivative(p, t + h / 2, q + h / 2 * k2[0], qd + h / 2 * k2[1])
    k4 = derivative(p, t + h, q + h * k3[0], qd + h * k3[1])
    return (q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            qd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))


# ------------------------------------------------------------------- the wire

class Leader(WireClient):
    def __init__(self, endpoint: str, run_id: str, password: str, schemas: Schemas,
                 wire: int = WIRE_VERSION) -> None:
        super().__init__(endpoint, run_id, NAME, password, schemas)
        self.wire = wire  # another version only to test that the orchestrator refuses it

    def run(self) -> int:
        subscribers = [
            self.session.declare_subscriber(self.key("clock"), self._on_sample),
            self.session.declare_subscriber(self.key("events/orchestrator"), self._on_sample),
            self.session.liveliness().declare_subscriber(f"cosim-alive/{self.run_id}/**",
                                                         self._on_token, history=True),
            self.session.declare_subscriber(f"cosim-hello/{self.run_id}/orchestrator", self._on_sample),
        ]
        token = self.session.liveliness().declare_token(f"cosim-alive/{self.run_id}/{NAME}/{self.nonce}")
        try:
            try:
                settings = self.handshake()
            except Ended as ended:
                print(f"conformance leader: {ended}; exiting", file=sys.stderr)
                return ended.code
            code = self.step(settings)
            self.send_counts(name=NAME, external=True)
            return code
        finally:
            token.undeclare()
            for subscriber in subscribers:
                subscriber.undeclare()
            self.session.close()

    def step(self, scenario: dict[str, Any]) -> int:
        """WIRE.md §4.3: at tick k publish x_0(t_k), then advance to t_k + h."""
        p = {name.removeprefix("leader."): value for name, value in scenario.items()
             if name.startswith("leader.")}
        h = scenario["simulation.step"]
        rho = reference(p, 0.0)
        q, qd, k = rho[0], rho[1], 0
        while True:
            item = self.take()
            if item is None:
                return 3  # the orchestrator vanished without an end (WIRE.md §4.4)
            kind, key, payload, sender = item
            if kind != "data":
                continue
            if not self.from_orchestrator(sender):
                continue
            message = json.loads(payload)
            if key == self.key("events/orchestrator"):
                if message.get("kind") == "end":
                    return 0
                continue
            if key != self.key("clock") or message.get("step") != k:
                continue
            t = k * h
            rho = reference(p, t)
            self.put(self.key("leader/state"), "leader_state",
                     {"step": k, "t": t, "q": q, "qd": qd, "u0": leader_input(p, q, qd, rho),
                      "reference": rho[0]})
            q, qd = rk4(p, t, h, q, qd)
            k += 1



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--password-file", type=Path, required=True)
    parser.add_argument("--schemas", type=Path, required=True)
    parser.add_argument("--wire", type=int, default=WIRE_VERSION,
                        help="say another wire version (to test the orchestrator's refusal)")
    args = parser.parse_args()
    password = args.password_file.read_text().strip()
    return Leader(args.endpoint, args.run_id, password, Schemas(args.schemas), args.wire).run()


if __name__ == "__main__":
    sys.exit(main())
