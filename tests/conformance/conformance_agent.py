"""An agent written from docs/WIRE.md and docs/PROTOCOL.md alone: zenoh-python, numpy, the
wire's JSON Schemas.

It imports nothing of the project (tests/conformance/ruff.toml enforces it): it is the proof
that the spec is enough to write a follower's controller that takes part in a run and gives
the reference's bits. Run it as agent-I, in place of `cosim agent --id I`:

    python tests/conformance/conformance_agent.py --id 3 --endpoint tcp/127.0.0.1:7447 \\
        --run-id r1 --password-file creds/agent-3.password --schemas orchestrator/bus/wire

What it does, in the order of WIRE.md §4 (the lifecycle):
1. log in as `agent-I` (Zenoh usrpwd) as a client of the router;
2. subscribe to its plant's state, to every agent's state and the leader's (it learns its
   in-neighbours only from the scenario, so it takes all and keeps its own), to the
   orchestrator's events, watch the tokens, subscribe to the hellos, declare its token;
3. adopt the scenario of the orchestrator's hello (WIRE.md §4.2), say hello every 50 ms
   naming the sources not heard yet, until go;
4. at each plant state of step k: forward it, decide every in-link's fate and hold the
   values (WIRE.md §5.2-§5.3), compute das-lewis (§5.4), put the control (the computation
   is agent_law.py, beside this file);
5. at the end event, put its counts until the recorder's receipt.

`--break KIND` breaks the contract on purpose at step `--break-step` (to test that the
orchestrator names it): `field` (a control without `u`), `step` (a control of another step),
`late` (the control after the step deadline), `silent` (nothing more from that step on),
`run-id` (joins another run's keys) and `wire` (says wire version 2).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import time
from pathlib import Path
from typing import Any

from agent_law import DasLewis, Link, graph_of, link_spec  # beside this file
from wire_kit import (  # beside this file, written from WIRE.md §1-§4 too
    HELLO_PERIOD_S,
    NO_ORCHESTRATOR_S,
    WIRE_VERSION,
    Ended,
    Schemas,
    WireClient,
    digest_of,
)

END_AFTER_LOSS_S = 2.0  # a token's end can overtake the end event sent just before it
BREAKS = ("field", "step", "late", "silent", "run-id", "wire")


# ------------------------------------------------------------------- the wire

class Agent(WireClient):
    def __init__(self, args: argparse.Namespace, password: str, schemas: Schemas) -> None:
        self.i = args.id
        self.brk, self.break_step = args.break_kind, args.break_step
        # another run's id: everything it says goes to keys the orchestrator does not hear
        run_id = args.run_id + ("-other" if self.brk == "run-id" else "")
        super().__init__(args.endpoint, run_id, f"agent-{self.i}", password, schemas)
        self.wire = 2 if self.brk == "wire" else WIRE_VERSION
        self.rejected = 0
        self.unknown: list[tuple[str, str, bytes, bytes | None]] = []  # nonce not yet announced
        self.own: dict[int, dict[str, Any]] = {}  # step -> the plant's state message
        self.sent: dict[int, dict[int, tuple[float, float]]] = {}  # source -> step -> (q, qd)
        self.lost: set[int] = set()
        self.ended = False
        self.orchestrator_gone: float | None = None

    def put(self, key: str, kind: str, message: dict[str, Any], checked: bool = True) -> None:
        super().put(key, kind, message, checked=checked and self.brk != "field")  # that break's point

    def owner(self, key: str) -> str | None:
        """Who may put on ``key`` (WIRE.md §2), for the nonce check."""
        rest = key.removeprefix(f"cosim/{self.run_id}/")
        if key.startswith(f"cosim-hello/{self.run_id}/"):
            return key.rsplit("/", 1)[1]
        if rest.startswith("plant/") or rest == "events/orchestrator":
            return "orchestrator"
        if rest == "leader/state":
            return "leader"
        if rest.startswith("agent/"):
            return f"agent-{rest.split('/')[1]}"
        return None

    def next_item(self, timeout: float | None) -> tuple[str, str, bytes, bytes | None] | None:
        """The next message whose sender checks out (tokens filed on the way); None on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self.orchestrator_gone is not None and \
                    time.monotonic() - self.orchestrator_gone > END_AFTER_LOSS_S:
                raise Ended(3, "the orchestrator vanished without an end")
            if "orchestrator" not in self.peers and time.monotonic() - self.opened > NO_ORCHESTRATOR_S:
                raise Ended(3, f"no orchestrator after {NO_ORCHESTRATOR_S:g} s")
            wait = 0.25 if deadline is None else min(0.25, deadline - time.monotonic())
            try:
                item = self.inbox.get(timeout=max(0.0, wait))
            except queue.Empty:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            kind, key, _payload, sender = item
            if kind != "data":
                parts = key.split("/")  # cosim-alive/<run>/<name>/<nonce>
                if len(parts) == 4 and kind == "alive":
                    self.peers.setdefault(parts[2], set()).add(parts[3].encode())
                    for early in self.unknown:  # kept until its sender's token came
                        self.inbox.put(early)
                    self.unknown.clear()
                elif len(parts) == 4 and parts[2] == "orchestrator":
                    self.orchestrator_gone = time.monotonic()
                continue
            owner = self.owner(key)
            if owner is None:
                continue
            if sender not in self.peers.get(owner, set()):
                known = any(sender in nonces for nonces in self.peers.values())
                if known:
                    self.rejected += 1  # another participant's nonce: not from the owner
                else:
                    self.unknown.append(item)
                continue
            return item

    def file(self, key: str, payload: bytes) -> None:
        """A data message, kept by source and step (WIRE.md §4.3: early ones are kept)."""
        rest = key.removeprefix(f"cosim/{self.run_id}/")
        try:
            message = json.loads(payload)
        except ValueError:
            self.rejected += 1
            return
        if rest == "events/orchestrator":
            if message.get("kind") == "end":
                self.ended = True
            elif message.get("kind") == "agent_lost" and isinstance(message.get("agent"), int):
                self.lost.add(message["agent"])
            return
        if rest == f"plant/{self.i}/state":
            if self.schemas.valid("plant_state", message):
                self.own.setdefault(message["step"], message)
            else:
                self.rejected += 1
            return
        kind, source = ("leader_state", 0) if rest == "leader/state" else ("agent_state", None)
        if source is None:
            parts = rest.split("/")
            if len(parts) != 3 or parts[0] != "agent" or parts[2] != "state":
                return
            source = int(parts[1])
        if source not in self.sent:
            return  # not one of our inputs
        if not self.schemas.valid(kind, message):
            self.rejected += 1
            return
        self.sent[source].setdefault(message["step"], (message["q"], message["qd"]))

    def run(self) -> int:
        run = self.run_id
        session = self.session
        subscribers = [session.declare_subscriber(self.key(rest), self._on_sample) for rest in
                       (f"plant/{self.i}/state", "agent/*/state", "leader/state",
                        "events/orchestrator")]
        subscribers.append(session.liveliness().declare_subscriber(f"cosim-alive/{run}/**",
                                                                   self._on_token, history=True))
        subscribers.append(session.declare_subscriber(f"cosim-hello/{run}/*", self._on_sample))
        token = session.liveliness().declare_token(f"cosim-alive/{run}/{self.name}/{self.nonce}")
        code = 0
        try:
            try:
                scenario = self.handshake()
                self.steps(scenario)
            except Ended as ended:
                print(f"conformance agent {self.i}: {ended}; exiting", file=sys.stderr)
                return ended.code
            self.send_counts(self.rejected, name=self.name, external=True)
            return code
        finally:
            token.undeclare()
            for subscriber in subscribers:
                subscriber.undeclare()
            session.close()

    def handshake(self) -> dict[str, Any]:
        """Hello until go; the orchestrator's scenario, adopted (WIRE.md §4.2)."""
        scenario: dict[str, Any] | None = None
        digest, sources, heard = None, set(), set()
        next_hello = 0.0
        while True:
            now = time.monotonic()
            if digest is not None and now >= next_hello:  # never a hello without a digest
                hello = {"wire": self.wire, "waiting": sorted(sources - heard), "go": False,
                         "digest": digest}
                session_key = f"cosim-hello/{self.run_id}/{self.name}"
                self.session.put(session_key, json.dumps(hello), attachment=self.nonce.encode())
                next_hello = now + HELLO_PERIOD_S
            item = self.next_item(HELLO_PERIOD_S)
            if item is None:
                continue
            _kind, key, payload, _sender = item
            if not key.startswith("cosim-hello/"):
                self.file(key, payload)
                if self.ended:
                    raise Ended(1, "the run ended before step 0")
                continue
            name = key.rsplit("/", 1)[1]
            heard.add(name)
            if name != "orchestrator":
                continue
            message = json.loads(payload)
            if scenario is None and isinstance(message.get("scenario"), dict) and \
                    digest_of(message["scenario"]) == message.get("digest"):
                scenario, digest = message["scenario"], message["digest"]
                sources = self.adopt(scenario)
            if message.get("go") and scenario is not None:
                return scenario

    def adopt(self, scenario: dict[str, Any]) -> set[str]:
        """Our in-links and controller from the scenario; the names of our sources."""
        _n, edges, b = graph_of(scenario)
        self.in_edges = [(j, a) for j, dst, a in edges if dst == self.i]
        self.b = b[self.i - 1]
        seed = scenario["simulation.seed"]
        self.inputs = [j for j, _a in self.in_edges] + ([0] if self.b > 0 else [])
        self.links = {j: Link(link_spec(scenario, j, self.i), seed, j, self.i) for j in self.inputs}
        self.sent = {j: {} for j in self.inputs}
        self.controller = DasLewis(scenario, self.i, self.in_edges, self.b)
        self.deadline = scenario.get("simulation.step_deadline", 5.0)
        return {"orchestrator", *(f"agent-{j}" if j else "leader" for j in self.inputs)}

    def wait(self, ready: Any) -> None:
        """File messages until ``ready()`` (or the end of the run)."""
        while not ready():
            item = self.next_item(None)
            if item is not None and not item[1].startswith("cosim-hello/"):
                self.file(item[1], item[2])
            if self.ended:
                raise Ended(0, "end of run")

    def steps(self, scenario: dict[str, Any]) -> None:
        """WIRE.md §4.3, agent i: forward the plant's state, hold the links' values, control."""
        held: dict[int, tuple[float, float]] = {}
        held_step: dict[int, int] = {}
        a_of = dict(self.in_edges)
        k = 0
        try:
            while True:
                self.wait(lambda k=k: k in self.own)
                plant = self.own.pop(k)
                if self.brk == "silent" and k >= self.break_step:
                    self.wait(lambda: False)  # says nothing more, until the end
                state = {"step": k, "t": plant["t"], "q": plant["q"], "qd": plant["qd"]}
                self.put(self.key(f"agent/{self.i}/state"), "agent_state", state)
                decisions = []
                for j in self.inputs:
                    fate, newer = self.links[j].fate(k)
                    if newer:
                        sent = self.links[j].newest
                        self.wait(lambda j=j, s=sent: s in self.sent[j] or j in self.lost)
                        if sent in self.sent[j]:
                            held[j], held_step[j] = self.sent[j][sent], sent
                    decision: dict[str, Any] = {"from": j, "fate": fate}
                    if j in held_step:
                        decision["age"] = k - held_step[j]
                    decisions.append(decision)
                neighbours = [(a_of[j], held[j]) for j, _a in self.in_edges if j in held]
                control = self.controller.step((plant["q"], plant["qd"]), neighbours, held.get(0))
                message = {"step": k, "t": plant["t"], **control, "links": decisions}
                self.broken(message, k)
                self.put(self.key(f"agent/{self.i}/control"), "agent_control", message)
                for source in self.sent.values():  # what no link can still ask for
                    for old in [s for s in source if s < k - 1000]:
                        del source[old]
                k += 1
        except Ended as ended:
            if ended.code != 0:
                raise

    def broken(self, message: dict[str, Any], k: int) -> None:
        """--break: the control of step --break-step, broken as asked."""
        if k != self.break_step:
            return
        if self.brk == "field":
            del message["u"]
            message["torque"] = 0.0
        elif self.brk == "step":
            message["step"] = k + 7
        elif self.brk == "late":
            time.sleep(self.deadline + 1.0)



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--id", type=int, required=True, help="the follower it controls")
    # each also from the environment `cosim conformance` gives it (WIRE.md §7)
    env = os.environ.get
    parser.add_argument("--endpoint", default=env("COSIM_ENDPOINT"))
    parser.add_argument("--run-id", default=env("COSIM_RUN_ID"))
    parser.add_argument("--password-file", type=Path, default=env("COSIM_PASSWORD_FILE"))
    parser.add_argument("--schemas", type=Path, default=env("COSIM_SCHEMAS"))
    parser.add_argument("--break", dest="break_kind", choices=BREAKS,
                        help="break the contract on purpose (to test that it is named)")
    parser.add_argument("--break-step", type=int, default=5)
    args = parser.parse_args()
    for name in ("endpoint", "run_id", "password_file", "schemas"):
        if getattr(args, name) is None:
            parser.error(f"--{name.replace('_', '-')} (or COSIM_{name.upper()}) is required")
    password = Path(args.password_file).read_text().strip()
    return Agent(args, password, Schemas(args.schemas)).run()


if __name__ == "__main__":
    sys.exit(main())
