"""Nobody on the bus can pass for a participant: the four attacks of issue 16, replayed.

Against a real `cosim run default --duration 3`, an attacker holding agent 5's
login (a participant of the run: the strongest position short of the owner's
own password) reads everyone's liveliness tokens, nonces included, and tries:

1. the orchestrator's nonce copied from its token, on 600 forged ``plant/2/state``;
2. a token declared under ``agent-2``, and forged controls of agent 2 with its nonce;
3. a token declared under ``agent-2`` and withdrawn again (a false "agent 2 lost");
4. a forged end event of the orchestrator, with its nonce, blaming agent 4.

The router drops each of them (they are not agent 5's keys), so no process
receives one: the run ends normally, its plant states equal `cosim reference`
bit for bit, nobody rejected or recorded anything foreign (there was nothing
to reject), and no fault is raised. The router does not count what it drops;
the attacker's own tally says what was sent. An outsider with no password, or
a wrong one, does not get a session at all.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh

from orchestrator.bus.access import new_passwords, participant_names, users_text, write_private
from orchestrator.bus.session import BusConnectError, free_loopback_port, open_session
from orchestrator.trace.reader import read_metadata
from tests.helpers.cosim import cosim, pid_alive, plant_states, summary
from tests.helpers.runs import finish, start_run, wait_until_stepping

RUN_ID = "forged-participants"
DURATION = "3"
PASSWORDS = new_passwords(participant_names(range(1, 6)))
FORGED_PLANT_STATES = 600


class Attacker:
    """A session logged in as agent 5 that watches the run's tokens and clock."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(endpoint, login=("agent-5", PASSWORDS["agent-5"]))
        self.nonces: dict[str, bytes] = {}
        self.step = 0
        self.sent: dict[str, int] = {}
        self._lock = threading.Lock()
        self._subs = [
            self.session.liveliness().declare_subscriber(f"cosim-alive/{RUN_ID}/**", self._on_token,
                                                         history=True),
            self.session.declare_subscriber(f"cosim/{RUN_ID}/clock", self._on_clock),
        ]

    def _on_token(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if sample.kind == zenoh.SampleKind.PUT and len(parts) == 4:
            with self._lock:
                self.nonces.setdefault(parts[2], parts[3].encode())

    def _on_clock(self, sample: zenoh.Sample) -> None:
        self.step = int(json.loads(sample.payload.to_bytes())["step"])

    def put(self, key: str, message: dict, nonce: bytes) -> None:
        self.session.put(f"cosim/{RUN_ID}/{key}", json.dumps(message).encode(), attachment=nonce,
                         congestion_control=zenoh.CongestionControl.BLOCK)
        self.sent[key] = self.sent.get(key, 0) + 1

    def attack(self) -> None:
        with self._lock:
            orchestrator = self.nonces["orchestrator"]
        # 1. the orchestrator's own nonce on forged states of plant 2
        for j in range(FORGED_PLANT_STATES):
            k = self.step + 1 + j % 3
            self.put("plant/2/state", {"step": k, "t": k * 1e-3, "q": 1e6, "qd": -1e6}, orchestrator)
        # 2. a token under agent-2, and controls of agent 2 with its nonce
        fake = b"f0rged0agent0two"
        token = self.session.liveliness().declare_token(f"cosim-alive/{RUN_ID}/agent-2/{fake.decode()}")
        for j in range(200):
            k = self.step + j % 3
            self.put("agent/2/control", {"step": k, "t": k * 1e-3, "u": 1e6, "e1": 0.0, "e2": 0.0,
                                         "r": 0.0, "f_hat": 0.0, "W": [0.0] * 10, "links": []}, fake)
        # 3. ... and the token withdrawn: agent 2 "lost"
        time.sleep(0.5)
        token.undeclare()
        # 4. the orchestrator's end event, blaming agent 4
        self.put("events/orchestrator", {"t": None, "step": self.step, "level": "info",
                                         "source": "orchestrator", "kind": "end",
                                         "message": "run aborted", "ok": False, "lost_agents": [4],
                                         "policy": "abort"}, orchestrator)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def reference_states(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, int], tuple[float, float]]:
    ref = tmp_path_factory.mktemp("ref")
    cosim("reference", "default", "--duration", DURATION, "--out", str(ref))
    return plant_states(ref / "trace.mcap")


def test_outsiders_get_no_session_and_participants_cannot_forge_each_other(
        tmp_path: Path, fmus: Path,
        reference_states: dict[tuple[int, int], tuple[float, float]]) -> None:
    out, port = tmp_path / "run", free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    users = tmp_path / "users"
    write_private(users, users_text(PASSWORDS))
    proc = start_run(out, RUN_ID, "--port", str(port), "--users", str(users), duration=DURATION)
    attacker = None
    try:
        pids = wait_until_stepping(out, RUN_ID, timeout=120.0)  # a loaded machine starts slowly
        for login in (None, ("orchestrator", "not-its-password"), ("agent-9", "x")):
            with pytest.raises(BusConnectError):
                open_session(endpoint, login=login).close()
        attacker = Attacker(endpoint)
        deadline = time.monotonic() + 10
        while len(attacker.nonces) < len(PASSWORDS) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert set(attacker.nonces) == set(PASSWORDS)  # a participant sees every nonce...
        attacker.attack()
        if not pid_alive(pids["orchestrator"]):
            proc.communicate(timeout=60)
            raise AssertionError("the run ended before the attacks were out: inconclusive")
        code, err = finish(proc, timeout=180)
    finally:
        if attacker is not None:
            attacker.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert attacker.sent == {"plant/2/state": FORGED_PLANT_STATES, "agent/2/control": 200,
                             "events/orchestrator": 1}
    # ... and none of it changed anything: no fault, the reference's plant states bit for bit
    assert code == 0, err[-3000:]
    assert "lost" not in err and summary(out)["error"] is None
    trace = out / "trace.mcap"
    assert plant_states(trace) == reference_states
    meta = read_metadata(trace)
    assert meta["end"]["ok"] is True and meta["end"]["lost_agents"] == []
    recording = meta["recording"]
    assert recording["complete"] is True, recording
    assert recording["foreign_messages"] == 0  # the router dropped them: nothing arrived
    assert {p["name"]: p.get("rejected", 0) for p in meta["participants"] if p["name"] != "recorder"} \
        == dict.fromkeys(PASSWORDS.keys() - {"recorder"}, 0)
