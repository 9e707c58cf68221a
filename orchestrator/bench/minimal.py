"""The minimal pattern: the bare run's lockstep in plain zenoh-python, as the bus's own yardstick.

The same processes (orchestrator, leader, one per agent; the router and a recorder in the
bench's process), the same keys (orchestrator/bus/topics.py) and the same payloads, byte for
byte the bare run's (orchestrator/bench/bare.py), so the same deliveries per step through the
router. What it leaves out is the project's skeleton around them: no mailbox (each process
blocks on its Zenoh FIFO channels in its main loop, one key at a time, in the order the step
needs them), no liveliness, handshake, nonce checks, counts, deadlines or event keys. Start:
each process declares its subscriptions and publishers, then a liveliness token; the
orchestrator waits for every token and steps.

Variants, to price each part of the skeleton on its own (`cosim bench`, JSON ``minimal``):
``attachment`` (every put carries a 16-byte sender nonce, every receiver reads and checks it),
``codec`` (orjson out and in, as the runs; without it the payloads are the same bytes,
prepared once, and not decoded), ``recorder`` ("decode": a FIFO channel on the router's session
decoding every message, as the issue's pattern; "count": only counted; None: none).

Run as ``python -m orchestrator.bench.minimal ROLE SPEC`` (ROLE: orchestrator, leader, agent-I;
SPEC: the JSON of `minimal_spec`); the orchestrator prints its timings as one JSON line.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import orjson
import zenoh

from orchestrator.bench.bare import _F, _Q, _QD, _U
from orchestrator.bench.cpu import CpuSampler
from orchestrator.bus.session import CLIENT_RUNTIME, free_loopback_port, open_router
from orchestrator.bus.topics import Topics

CAPACITY = 1 << 16
START_TIMEOUT_S = 60.0
NONCE = b"0123456789abcdef"


def minimal_spec(scenario: Path, steps: int, endpoint: str, run_id: str, attachment: bool = False,
                 codec: bool = True) -> dict[str, Any]:
    """What every role needs: the graph, the controls' weight count, the run's keys."""
    from agents.links import LEADER
    from orchestrator.scenario import load

    loaded = load(str(scenario), duration=steps * 0.001)
    nodes = {i: loaded.follower_node(i) for i in loaded.followers}
    return {"endpoint": endpoint, "run_id": run_id, "steps": steps, "attachment": attachment,
            "codec": codec, "followers": loaded.followers,
            # in the order the bare node fetches them (node.inputs), the leader as "leader"
            "sources": {str(i): ["leader" if s == LEADER else s for s in node.inputs]
                        for i, node in nodes.items()},
            "weights": {str(i): int(node.controller.law.basis.size) for i, node in nodes.items()}}


def _session(spec: dict[str, Any]) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([spec["endpoint"]]))
    return zenoh.open(config)


class Wire:
    """One process's puts and takes, with or without the attachment and the codec."""

    def __init__(self, session: zenoh.Session, spec: dict[str, Any]) -> None:
        self.session = session
        self.attachment = NONCE if spec["attachment"] else None
        self.codec = spec["codec"]
        self.rejected = 0

    def publisher(self, key: str) -> zenoh.Publisher:
        return self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                              express=False)

    def subscriber(self, key: str) -> Any:
        return self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(CAPACITY))

    def put(self, publisher: zenoh.Publisher, message: dict[str, Any], ready: bytes) -> None:
        publisher.put(orjson.dumps(message) if self.codec else ready, attachment=self.attachment)

    def take(self, subscriber: Any) -> Any:
        sample = subscriber.recv()
        if self.attachment is not None:
            sent_by = sample.attachment
            if sent_by is None or sent_by.to_bytes() != NONCE:
                self.rejected += 1
        payload = sample.payload.to_bytes()
        return orjson.loads(payload) if self.codec else payload


def _announce(session: zenoh.Session, topics: Topics, name: str) -> Any:
    return session.liveliness().declare_token(topics.alive(name, "0" * 16))


def _control(k: int, t: float, weights: int, sources: list[Any]) -> dict[str, Any]:
    """The bare node's control message (orchestrator/bench/bare.py `BareNode.step`)."""
    return {"step": k, "t": t, "u": _U, "e1": _Q, "e2": _QD, "r": _F, "f_hat": _U,
            "W": [_U] * weights,
            "links": [{"from": source if source != "leader" else 0, "fate": "delivered", "age": 0}
                      for source in sources]}


def run_agent(spec: dict[str, Any], i: int) -> None:
    session = _session(spec)
    topics, wire = Topics(spec["run_id"]), Wire(session, spec)
    sources = spec["sources"][str(i)]
    own = wire.subscriber(topics.plant_state(i))
    ins = [wire.subscriber(topics.leader_state if s == "leader" else topics.agent_state(s))
           for s in sources]
    state_pub = wire.publisher(topics.agent_state(i))
    control_pub = wire.publisher(topics.agent_control(i))
    weights, h = spec["weights"][str(i)], 0.001
    ready_state = orjson.dumps({"step": 0, "t": 0.0, "q": _Q, "qd": _QD})
    ready_control = orjson.dumps(_control(0, 0.0, weights, sources))
    token = _announce(session, topics, f"agent-{i}")
    for k in range(spec["steps"]):
        mine = wire.take(own)
        t = mine["t"] if wire.codec else k * h
        wire.put(state_pub, {"step": k, "t": t, "q": _Q, "qd": _QD}, ready_state)
        for subscriber in ins:
            wire.take(subscriber)
        wire.put(control_pub, _control(k, t, weights, sources), ready_control)
    token.undeclare()
    session.close()


def run_leader(spec: dict[str, Any]) -> None:
    session = _session(spec)
    topics, wire = Topics(spec["run_id"]), Wire(session, spec)
    clock, state = wire.subscriber(topics.clock), wire.publisher(topics.leader_state)
    ready = orjson.dumps({"step": 0, "t": 0.0, "q": _Q, "qd": _QD, "u0": _U, "reference": _F})
    token = _announce(session, topics, "leader")
    for k in range(spec["steps"]):
        wire.take(clock)
        wire.put(state, {"step": k, "t": k * 0.001, "q": _Q, "qd": _QD, "u0": _U, "reference": _F}, ready)
    token.undeclare()
    session.close()


def run_orchestrator(spec: dict[str, Any]) -> None:
    session = _session(spec)
    topics, wire = Topics(spec["run_id"]), Wire(session, spec)
    followers = spec["followers"]
    controls, leader = wire.subscriber(topics.all_controls), wire.subscriber(topics.leader_state)
    clock = wire.publisher(topics.clock)
    states = {i: wire.publisher(topics.plant_state(i)) for i in followers}
    bundle = wire.publisher(topics.plant_truths)
    ready_clock = orjson.dumps({"step": 0, "t": 0.0})
    ready_state = orjson.dumps({"step": 0, "t": 0.0, "q": _Q, "qd": _QD})
    ready_bundle = orjson.dumps({"step": 0, "t": 0.0, "f": {str(i): _F for i in followers}})
    everyone = {"leader", *(f"agent-{i}" for i in followers)}
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        seen = {str(reply.ok.key_expr).split("/")[2] for reply in
                session.liveliness().get(topics.alive_all, timeout=1.0) if reply.ok is not None}
        if everyone <= seen:
            break
        time.sleep(0.02)
    else:
        raise SystemExit(f"minimal: not every process came within {START_TIMEOUT_S:g} s")
    durations = []
    began = time.monotonic()
    for k in range(spec["steps"]):
        started = time.perf_counter()
        t = k * 0.001
        wire.put(clock, {"step": k, "t": t}, ready_clock)
        for i in followers:
            wire.put(states[i], {"step": k, "t": t, "q": _Q, "qd": _QD}, ready_state)
        wire.put(bundle, {"step": k, "t": t, "f": {str(i): _F for i in followers}}, ready_bundle)
        for _ in followers:
            wire.take(controls)
        while leader.try_recv() is not None:  # the orchestrator hears the leader, as in a run
            pass
        durations.append(time.perf_counter() - started)
    ended = time.monotonic()
    durations.sort()
    print(json.dumps({"steps": len(durations), "total_s": sum(durations),
                      "p50_us": 1e6 * durations[len(durations) // 2],
                      "p99_us": 1e6 * durations[min(len(durations) - 1, int(0.99 * len(durations)))],
                      "stepping_monotonic_s": [began, ended], "rejected": wire.rejected}), flush=True)
    session.close()


class MinimalRecorder:
    """A FIFO channel on the router's session that takes every message (decoding it, or not)."""

    def __init__(self, router: zenoh.Session, topics: Topics, decode: bool) -> None:
        self.subscriber = router.declare_subscriber(topics.all, zenoh.handlers.FifoChannel(CAPACITY))
        self.decode, self.messages = decode, 0
        self.thread = threading.Thread(target=self._drain, name="minimal recorder", daemon=True)
        self.thread.start()

    def _drain(self) -> None:
        try:
            for sample in self.subscriber.handler:
                payload = sample.payload.to_bytes()
                if self.decode:
                    orjson.loads(payload)
                self.messages += 1
        except zenoh.ZError:
            pass

    def close(self, expected: int, timeout_s: float = 10.0) -> None:
        until = time.monotonic() + timeout_s
        while self.messages < expected and time.monotonic() < until:
            time.sleep(0.01)
        self.subscriber.undeclare()
        self.thread.join(2.0)


def minimal_lockstep(scenario: Path, steps: int, work: Path, recorder: str | None = "decode",
                     attachment: bool = False, codec: bool = True) -> dict[str, Any]:
    """One run of the minimal pattern: steps/s and CPU per step per process, as `lockstep`'s."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    run_id = f"minimal{os.getpid()}{int(time.monotonic() * 1000)}"
    spec = minimal_spec(scenario, steps, endpoint, run_id, attachment, codec)
    router = open_router(endpoint)
    topics = Topics(run_id)
    taker = MinimalRecorder(router, topics, recorder == "decode") if recorder else None
    env = {**os.environ}
    env.setdefault("ZENOH_RUNTIME", CLIENT_RUNTIME)  # as the run's processes set it for themselves
    out = work / run_id
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "orchestrator.bench.minimal"]
    text = json.dumps(spec)
    names = ["leader", *(f"agent-{i}" for i in spec["followers"])]
    procs = {name: subprocess.Popen([*argv, name, text], env=env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=open(out / f"{name}.log", "wb"))
             for name in names}
    try:
        orchestrator = subprocess.Popen([*argv, "orchestrator", text], env=env, stdin=subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=open(out / "orchestrator.log", "wb"))
        sampler = CpuSampler({"launcher": os.getpid(), "orchestrator": orchestrator.pid,
                              **{name: proc.pid for name, proc in procs.items()}})
        from orchestrator.bench.runs import _sample_until_exit

        code = _sample_until_exit(sampler, orchestrator, list(procs.values()))
        said = orchestrator.stdout.read().decode() if orchestrator.stdout else ""
        for proc in procs.values():
            proc.wait(timeout=30)
        if taker is not None:
            per_step = 3 + 3 * len(spec["followers"])  # clock, states, bundle; leader; agents' two
            taker.close(steps * per_step)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        router.close()
    if code != 0 or not said.strip():
        raise RuntimeError(f"the minimal pattern failed (exit {code}): "
                           f"{(out / 'orchestrator.log').read_text(errors='replace')[-300:]}")
    result = json.loads(said.strip().splitlines()[-1])
    window = result["stepping_monotonic_s"]
    return {"followers": len(spec["followers"]), "steps": steps, "recorder": recorder,
            "attachment": attachment, "codec": codec, "steps_per_s": steps / result["total_s"],
            "step_p50_us": result["p50_us"], "step_p99_us": result["p99_us"],
            "recorded": taker.messages if taker else None,
            "cpu_us_per_step": sampler.per_step_us(window[0], window[1], steps)}


def main(argv: list[str]) -> int:
    role, spec = argv[0], json.loads(argv[1])
    if role == "orchestrator":
        run_orchestrator(spec)
    elif role == "leader":
        run_leader(spec)
    else:
        run_agent(spec, int(role.split("-")[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
