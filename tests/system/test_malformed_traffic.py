"""Hostile traffic on a running run's keys changes nothing: the run completes, bit for bit.

The receivers' own checks, behind the router's: every message here is sent with
the login of the key's owner (the run is given its users with `--users`, and
this test holds every password), so the router lets it through, as it would
from a participant that misbehaves. What an outsider or another participant
cannot send at all is tests/system/test_forged_participants.py.

While `cosim run default --duration 2` runs, this test's own Zenoh sessions
publish a hypothesis-drawn batch of bad messages on the run's key
expressions: wrong types, missing fields, huge values, NaN/Infinity JSON
tokens, stale and future step numbers, garbage bytes, non-object JSON, and
well-formed state / control / clock messages claiming to come from another
node. Each carries no attachment, a random (forged) attachment, or the real
nonce of a *different* participant than the key's owner, copied from that
participant's liveliness token `cosim-alive/<run>/<name>/<nonce>`. None is
sent with the owner's own nonce: that is the one credential the scheme
trusts, and a message with it is indistinguishable from the owner's.

Targets: agent 3 (its plant's state, in-neighbour 2's state, the leader's
state), the orchestrator (agents' controls, a control of a node that does not
exist) and the leader (clock ticks).

What must hold: exit 0; plant states equal to `cosim reference` bit for bit;
every copied-credential message counted as rejected by the process it was
aimed at (count messages in the trace); `recording.foreign_messages` equal to
the number of messages this test published.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from orchestrator.bus.access import new_passwords, participant_names, users_text, write_private
from orchestrator.bus.session import free_loopback_port, open_session
from orchestrator.trace.contract import FOREIGN
from orchestrator.trace.inspect import inspect_trace
from orchestrator.trace.reader import TraceContents, iter_records, read_metadata
from tests.helpers.cosim import cosim, pid_alive, plant_states, summary
from tests.helpers.runs import finish, start_run, wait_until_stepping

N_MESSAGES = 300
LAST_STEP = 1700  # of the 2000 steps: the batch is out before the run ends
PARTICIPANTS = ["recorder", "leader", "orchestrator", *(f"agent-{i}" for i in range(1, 6))]
# key (under cosim/<run>/) -> (owner, the process that receives it)
TARGETS = {
    "agent/2/state": ("agent-2", "agent-3"),
    "plant/3/state": ("orchestrator", "agent-3"),
    "leader/state": ("leader", "agent-3"),
    "agent/3/control": ("agent-3", "orchestrator"),
    "agent/1/control": ("agent-1", "orchestrator"),
    "agent/7/control": ("agent-7", "orchestrator"),  # no such follower
    "clock": ("orchestrator", "leader"),
}
REL = "__relative_step__"  # placeholder: the step is the run's current step plus this offset


@dataclass(frozen=True)
class Bad:
    key: str  # under cosim/<run>/
    kind: str  # "well-formed" (a valid message of the key's kind) or "malformed"
    body: Any  # bytes as they are, or JSON-able data (NaN/inf become NaN/Infinity tokens)
    attach: str  # "none", "random" or "copy:<participant>" (another participant's nonce)


# --------------------------------------------------------------------------- strategies

finite = st.floats(allow_nan=False, allow_infinity=False)
nonfinite = st.sampled_from([float("nan"), float("inf"), float("-inf")])
huge = st.one_of(st.sampled_from([1e308, -1e308, 10**400, -(10**400), 2**63, 2**64 + 1]),
                 st.text(min_size=1000, max_size=5000))
wrong_type = st.one_of(st.none(), st.booleans(), st.text(max_size=20), st.lists(finite, max_size=3),
                       st.dictionaries(st.text(max_size=5), finite, max_size=2))
step = st.one_of(
    st.tuples(st.just(REL), st.integers(-500, -1)),  # stale
    st.tuples(st.just(REL), st.integers(0, 3)),  # current or just ahead
    st.tuples(st.just(REL), st.integers(10, 10**6)),  # future
    st.sampled_from([-1, -(10**9), 10**18, 10**30]),  # negative or absurd
)
value = st.one_of(finite, nonfinite, huge, wrong_type)


def fields(names: list[str], good: st.SearchStrategy[Any]) -> st.SearchStrategy[dict[str, Any]]:
    """A message with these fields: each good, bad or missing."""
    return st.fixed_dictionaries({}, optional={n: st.one_of(good, value) for n in names})


def well_formed(key: str) -> st.SearchStrategy[dict[str, Any]]:
    if key.endswith("/state"):
        return st.fixed_dictionaries({"step": step, "t": finite, "q": finite, "qd": finite})
    if key.endswith("/control"):
        return st.fixed_dictionaries({
            "step": step, "t": finite, "u": finite, "e1": finite, "e2": finite, "r": finite,
            "f_hat": finite, "W": st.lists(finite, min_size=10, max_size=10),
            "links": st.lists(st.fixed_dictionaries({
                "from": st.integers(0, 5), "fate": st.sampled_from(["delivered", "dropped", "delayed"]),
                "age": st.integers(0, 9)}), max_size=3)})
    return st.fixed_dictionaries({"step": step, "t": finite})


def malformed(key: str) -> st.SearchStrategy[Any]:
    names = {"clock": ["step", "t"]}.get(key, ["step", "t", "q", "qd", "u", "W"])
    return st.one_of(
        fields(names, st.one_of(step, finite)),  # wrong types, missing fields, huge, NaN/inf
        st.binary(max_size=200),  # garbage bytes
        st.sampled_from([b"", b"{", b"\xff\xfe\x00", b'{"step": NaN}', b'{"step": 1, "t": Infinity}',
                         b"[" * 5000 + b"]" * 5000, b'{"step": 1e999, "t": -Infinity, "q": NaN}']),
        st.one_of(st.lists(finite, max_size=4), st.integers(), st.text(max_size=20), st.none(),
                  st.booleans()),  # JSON that is not an object
    )


@st.composite
def bad_message(draw: st.DrawFn) -> Bad:
    key = draw(st.sampled_from(sorted(TARGETS)))
    owner = TARGETS[key][0]
    attach = draw(st.sampled_from(["none", "random", "copy", "copy"]))
    if attach == "copy":
        attach = "copy:" + draw(st.sampled_from([p for p in PARTICIPANTS if p != owner]))
    if draw(st.booleans()):
        return Bad(key, "well-formed", draw(well_formed(key)), attach)  # claims to be the owner's
    return Bad(key, "malformed", draw(malformed(key)), attach)


def draw_batch(n: int) -> list[Bad]:
    """n messages, one per hypothesis example, the same every time (derandomized)."""
    batch: list[Bad] = []

    @settings(max_examples=n, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(bad_message())
    def collect(message: Bad) -> None:
        batch.append(message)

    collect()
    return batch


# --------------------------------------------------------------------------- publishing


def encode(body: Any, current: int) -> bytes:
    if isinstance(body, bytes):
        return body

    def resolve(value: Any) -> Any:
        if isinstance(value, tuple) and len(value) == 2 and value[0] == REL:
            return current + value[1]
        return value

    if isinstance(body, dict):
        body = {k: resolve(v) for k, v in body.items()}
    try:
        return json.dumps(body).encode()  # allow_nan: NaN, Infinity, -Infinity tokens
    except (ValueError, RecursionError):
        return repr(body).encode()


# every participant of the default scenario, and agent 7, which the test alone logs in as
PASSWORDS = new_passwords([*participant_names(range(1, 6)), "agent-7"])


class Bus:
    """The test's own sessions on the run's router, one logged in as each owner of a target key:
    nonces from liveliness, the clock, publishing."""

    def __init__(self, endpoint: str, run_id: str) -> None:
        self.run_id = run_id
        self.as_owner = {owner: open_session(endpoint, login=(owner, PASSWORDS[owner]))
                         for owner, _to in TARGETS.values()}
        self.session = self.as_owner["orchestrator"]
        self.nonces: dict[str, bytes] = {}
        self.step = 0
        self.published: list[tuple[str, bytes]] = []  # (topic, payload) of every message we sent
        self._lock = threading.Lock()
        self._subs = [
            self.session.liveliness().declare_subscriber(f"cosim-alive/{run_id}/**", self._on_token,
                                                         history=True),
            self.session.declare_subscriber(f"cosim/{run_id}/clock", self._on_clock),
        ]

    def _on_token(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if sample.kind == zenoh.SampleKind.PUT and len(parts) == 4:
            with self._lock:
                self.nonces[parts[2]] = parts[3].encode()

    def _on_clock(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        with self._lock:
            genuine = attachment is not None and attachment.to_bytes() == self.nonces.get("orchestrator")
        if genuine:  # our own clock ticks arrive here too
            self.step = int(json.loads(sample.payload.to_bytes())["step"])

    def publish(self, message: Bad) -> None:
        if message.attach == "none":
            attachment = None
        elif message.attach == "random":
            attachment = secrets.token_hex(8).encode()
        else:
            with self._lock:
                attachment = self.nonces[message.attach.removeprefix("copy:")]
        topic, payload = f"cosim/{self.run_id}/{message.key}", encode(message.body, self.step)
        self.as_owner[TARGETS[message.key][0]].put(
            topic, payload, attachment=attachment,
            congestion_control=zenoh.CongestionControl.BLOCK)  # as participants do
        self.published.append((topic, payload))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for session in self.as_owner.values():
            session.close()


# --------------------------------------------------------------------------- the test


def genuine_plant_states(trace: Path, published: list[tuple[str, bytes]]
                         ) -> dict[tuple[int, int], tuple[float, float]]:
    """plant_states of the trace as readers see it, after checking where ours went.

    Every message this test published must be in the trace (recognised by its
    exact bytes), and on a channel the recorder marked foreign; readers leave
    those out, so the plant states are the participants' alone.
    """
    ours = Counter(published)
    contents = TraceContents()
    for topic, record in iter_records(trace, contents, include_foreign=True):
        if ours[(topic, record.data)] > 0:
            assert FOREIGN in contents.channels[record.channel_id].metadata, topic
            ours[(topic, record.data)] -= 1
    assert sum(ours.values()) == 0, "some of our messages are missing from the trace"
    return plant_states(trace)


def counts_in(trace: Path) -> dict[str, dict[str, Any]]:
    counts = {}
    for topic, record in iter_records(trace, TraceContents()):
        if "/count/" in topic:
            message = json.loads(record.data)
            if isinstance(message, dict) and "rss_start_kb" in message:  # a participant's
                counts[message["process"]] = message
    return counts


def expected_rejections(batch: list[Bad]) -> dict[str, int]:
    """Per receiving process: the messages it must reject — all of ours that reach it.

    A known nonce on someone else's key is rejected at once; a message with no
    or a random attachment comes from a sender that never announced itself, is
    parked (never reaching the logic) and counted as rejected at the end.
    """
    expected = dict.fromkeys(("agent-3", "orchestrator", "leader"), 0)
    for m in batch:
        expected[TARGETS[m.key][1]] += 1
        if m.key == "leader/state":  # the orchestrator listens too, to tell a hung leader apart
            expected["orchestrator"] += 1
    return expected


BATCH = draw_batch(N_MESSAGES)



def test_the_batch_covers_every_target_and_kind() -> None:
    assert len(BATCH) == N_MESSAGES
    # Deterministic from one process to the next (derandomized). Not compared with a second draw
    # in this process: Hypothesis also draws constants from the modules loaded so far, so a draw
    # after other test modules were imported differs from the one made at import.
    draw = [sys.executable, "-c", "import tests.system.test_malformed_traffic as t; print(repr(t.BATCH))"]
    draws = [subprocess.run(draw, cwd=Path(__file__).parents[2], capture_output=True, text=True,
                            check=True).stdout for _ in range(2)]
    assert draws[0] == draws[1] and draws[0].count("Bad(") == N_MESSAGES
    assert {m.key for m in BATCH} == set(TARGETS)
    assert {m.attach.split(":")[0] for m in BATCH} == {"none", "random", "copy"}
    assert all(n > 0 for n in expected_rejections(BATCH).values())
    assert {m.kind for m in BATCH} == {"well-formed", "malformed"}
    assert any(isinstance(m.body, bytes) for m in BATCH)
    assert any(m.kind == "malformed" and not isinstance(m.body, dict | bytes) for m in BATCH)


def run_with_traffic(tmp_path: Path, run_id: str, batch: list[Bad]) -> tuple[Path, int, str, Bus]:
    out = tmp_path / "run"
    port = free_loopback_port()
    users = tmp_path / "users"
    write_private(users, users_text(PASSWORDS))
    proc = start_run(out, run_id, "--port", str(port), "--users", str(users), duration="2")
    bus: Bus | None = None
    try:
        pids = wait_until_stepping(out, run_id)
        bus = Bus(f"tcp/127.0.0.1:{port}", run_id)
        deadline = time.monotonic() + 10
        while len(bus.nonces) < len(PARTICIPANTS) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert set(bus.nonces) == set(PARTICIPANTS), bus.nonces
        first = bus.step
        for j, message in enumerate(batch):  # spread evenly over the steps up to LAST_STEP
            due = first + j * (LAST_STEP - first) / len(batch)
            while bus.step < due and proc.poll() is None:
                time.sleep(0.001)
            bus.publish(message)
        if not pid_alive(pids["orchestrator"]):
            _out, err = proc.communicate(timeout=60)
            raise AssertionError(f"the run ended (exit {proc.returncode}) before the batch was out: "
                                 f"inconclusive\n{err[-3000:]}")
        code, err = finish(proc, timeout=180)
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return out, code, err, bus


@pytest.fixture(scope="module")
def reference_states(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, int], tuple[float, float]]:
    ref = tmp_path_factory.mktemp("ref")
    cosim("reference", "default", "--duration", "2", "--out", str(ref))
    return plant_states(ref / "trace.mcap")


CASES = {
    # well-formed messages from senders that never announced themselves: parked, recorded as foreign
    "unannounced-well-formed": (lambda m: m.kind == "well-formed" and not m.attach.startswith("copy:"),
                                None),
    # well-formed messages with another participant's real nonce: rejected by the receiver
    "copied-credential-well-formed": (lambda m: m.kind == "well-formed" and m.attach.startswith("copy:"),
                                      None),
    # malformed messages from unannounced senders: parked, recorded as foreign, then read by metrics
    "unannounced-malformed": (lambda m: m.kind == "malformed" and not m.attach.startswith("copy:"),
                              None),
    # everything: malformed with copied credentials too
    "everything": (lambda m: True, None),
}


@pytest.mark.parametrize("case", [
    pytest.param(name, marks=[pytest.mark.xfail(strict=True, reason=bug)] if bug else [])
    for name, (_keep, bug) in CASES.items()])
def test_bad_traffic_changes_nothing(tmp_path: Path, fmus: Path, case: str,
                                     reference_states: dict[tuple[int, int], tuple[float, float]]) -> None:
    keep, _bug = CASES[case]
    batch = [m for m in BATCH if keep(m)]
    assert len(batch) > 20
    out, code, err, bus = run_with_traffic(tmp_path, f"malformed-{case}", batch)
    trace = out / "trace.mcap"
    assert len(bus.published) == len(batch)
    # what the run computed: nothing of ours reached the logic
    assert genuine_plant_states(trace, bus.published) == reference_states
    counts = counts_in(trace)
    expected = expected_rejections(batch)
    assert {p: counts[p]["rejected"] for p in expected} == expected
    # what the run reports
    recording = read_metadata(trace)["recording"]
    assert recording["foreign_messages"] == len(batch), recording
    assert recording["complete"] is True, recording
    assert code == 0, err[-3000:]
    assert summary(out)["recording"]["foreign_messages"] == len(batch)
    # what `cosim inspect` shows: ours apart, by the index and by a full pass alike
    for report in (inspect_trace(trace), inspect_trace(trace, t_from=0.0)):
        assert sum(f["messages"] for f in report["foreign"]) == len(batch), report["foreign"]
