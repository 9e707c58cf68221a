"""The router's rules, on a real router in this process: each user publishes only what it owns.

And the two pieces around them: a password or users file anyone else can read
is refused (one line, exit 2, nothing started), and a SIGTERM inside a
`signals_deferred` block takes effect only at its end (a message is sent and
counted, or neither).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from orchestrator.bus.access import new_passwords, users_text, write_private
from orchestrator.bus.session import BusConnectError, free_loopback_port, open_router, open_session
from orchestrator.bus.topics import topic_owner
from tests.helpers.cosim import REPO

NAMES = ["orchestrator", "leader", "recorder", "agent-1", "agent-2", "plant-2"]  # plant-2: a device
KEYS = ["clock", "plant/1/state", "plant/2/truth", "leader/state", "agent/1/control", "agent/2/state",
        "agent/12/state", "events/orchestrator", "events/agent-1", "count/recorder", "count/agent-2",
        "events", "foreign/key", "plant/2/torque", "device/2/state", "device/1/state",
        "events/plant-2", "count/plant-1"]
RUN = "acl"
OWN_KEY = {"orchestrator": "clock", "leader": "leader/state", "recorder": "count/recorder",
           "agent-1": "agent/1/control", "agent-2": "agent/2/state",
           "plant-2": "device/2/state"}  # one key each may put on
PROBE = b"probe"  # put until every subscriber hears it: their subscriptions have reached the router
END = b"end"  # a marker's payload: a session's messages reach the router in order, so once its
# marker has arrived, everything that session put before it has been let through or refused
WAIT_S = 60.0  # for what a test waits on: generous, as CI is a loaded 2-core machine


def wait_until(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"never: {what}"
        time.sleep(0.02)


def test_each_user_puts_only_on_its_own_keys_and_tokens() -> None:
    passwords = new_passwords(NAMES)
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint, users=passwords, run_id=RUN)
    arrived: list[tuple[str, str]] = []
    tokens: list[str] = []
    acks: list[str] = []  # who sent a receipt of counts: the recorder alone may
    sessions: dict[str, zenoh.Session] = {}
    try:
        ended: set[str] = set()  # who sent its end marker

        def on_sample(sample: zenoh.Sample) -> None:
            sender = sample.attachment.to_bytes().decode()
            if sample.payload.to_bytes() == END:
                ended.add(sender)
            else:
                arrived.append((sender, str(sample.key_expr).split("/", 2)[2]))

        router.declare_subscriber(f"cosim/{RUN}/**", on_sample)
        router.liveliness().declare_subscriber(f"cosim-alive/{RUN}/**", lambda s: tokens.append(
            str(s.key_expr)), history=True)
        for name in NAMES:
            sessions[name] = open_session(endpoint, login=(name, passwords[name]))
        with pytest.raises(BusConnectError):
            open_session(endpoint, login=("orchestrator", passwords["leader"]))
        with pytest.raises(BusConnectError):
            open_session(endpoint)
        held = []
        router.declare_subscriber(f"cosim-ack/{RUN}/*", lambda s: acks.append(
            s.attachment.to_bytes().decode()))
        for name, session in sessions.items():
            for key in KEYS:
                session.put(f"cosim/{RUN}/{key}", b"{}", attachment=name.encode())
            session.put(f"cosim-ack/{RUN}/agent-1", b"", attachment=name.encode())
            for owner in ("agent-1", name):
                held.append(session.liveliness().declare_token(f"cosim-alive/{RUN}/{owner}/{name}"))
            session.put(f"cosim/{RUN}/{OWN_KEY[name]}", END, attachment=name.encode())
        wait_until(lambda: ended == set(NAMES), "every session's end marker arrived")
    finally:
        for session in sessions.values():
            session.close()
        router.close()
    expected = {(name, key) for name in NAMES for key in KEYS
                if topic_owner(f"cosim/{RUN}/{key}") == name}
    assert set(arrived) == expected
    assert len(arrived) == len(expected)
    assert acks == ["recorder"]
    assert set(tokens) == {f"cosim-alive/{RUN}/{name}/{name}" for name in NAMES}


def test_the_truth_values_reach_the_recorder_alone() -> None:
    """f_i is what the agents' networks learn: the router keeps it from them even when they
    subscribe to the whole run; every other key of the run reaches everyone."""
    passwords = new_passwords(NAMES)
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint, users=passwords, run_id=RUN)
    heard: dict[str, list[str]] = {name: [] for name in NAMES}
    marks: dict[str, list[bytes]] = {name: [] for name in NAMES}  # the probes and markers heard

    def on_sample(name: str, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if payload in (PROBE, END):
            marks[name].append(payload)
        else:
            heard[name].append(str(sample.key_expr).split("/", 2)[2])
    sessions: dict[str, zenoh.Session] = {}
    try:
        for name in NAMES:
            sessions[name] = open_session(endpoint, login=(name, passwords[name]))
            sessions[name].declare_subscriber(f"cosim/{RUN}/**", lambda s, name=name: on_sample(name, s))

        def everyone_heard(mark: bytes) -> bool:
            return all(mark in marks[name] for name in NAMES if name != "orchestrator")

        clock = f"cosim/{RUN}/clock"
        wait_until(lambda: sessions["orchestrator"].put(clock, PROBE) or everyone_heard(PROBE),
                   "every subscription reached the router")
        for key in ("plant/truths", "plant/2/truth", "plant/1/state", "clock"):
            sessions["orchestrator"].put(f"cosim/{RUN}/{key}", b"{}")
        sessions["orchestrator"].put(clock, END)
        wait_until(lambda: everyone_heard(END), "every session heard the end marker")
    finally:
        for session in sessions.values():
            session.close()
        router.close()
    assert sorted(heard["recorder"]) == ["clock", "plant/1/state", "plant/2/truth", "plant/truths"]
    for name in ("leader", "agent-1", "agent-2"):  # (the orchestrator hears its own puts locally)
        assert sorted(heard[name]) == ["clock", "plant/1/state"], name


def test_a_devices_state_reaches_the_orchestrator_and_the_recorder_alone() -> None:
    """A device's state carries its plant's truth (docs/WIRE.md §8.2): the router keeps it from
    the agents and the leader even when they subscribe to the whole run."""
    passwords = new_passwords(NAMES)
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint, users=passwords, run_id=RUN)
    heard: dict[str, list[str]] = {name: [] for name in NAMES}
    marks: dict[str, list[bytes]] = {name: [] for name in NAMES}

    def on_sample(name: str, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        (marks[name] if payload in (PROBE, END) else heard[name]).append(
            payload if payload in (PROBE, END) else str(sample.key_expr).split("/", 2)[2])
    sessions: dict[str, zenoh.Session] = {}
    try:
        for name in NAMES:
            sessions[name] = open_session(endpoint, login=(name, passwords[name]))
            sessions[name].declare_subscriber(f"cosim/{RUN}/**", lambda s, name=name: on_sample(name, s))
        device, events = sessions["plant-2"], f"cosim/{RUN}/events/plant-2"

        def everyone_heard(mark: bytes) -> bool:
            return all(mark in marks[name] for name in NAMES if name != "plant-2")

        wait_until(lambda: device.put(events, PROBE) or everyone_heard(PROBE),
                   "every subscription reached the router")
        device.put(f"cosim/{RUN}/device/2/state", b"{}")
        device.put(events, END)  # after the state, on the same session: in order
        wait_until(lambda: everyone_heard(END), "every session heard the end marker")
    finally:
        for session in sessions.values():
            session.close()
        router.close()
    for name in ("orchestrator", "recorder"):
        assert heard[name] == ["device/2/state"], name
    for name in ("leader", "agent-1", "agent-2"):
        assert heard[name] == [], name


def test_a_users_file_others_can_read_is_refused_before_anything_starts(tmp_path: Path) -> None:
    users = tmp_path / "users"
    write_private(users, users_text(new_passwords(NAMES)))
    users.chmod(0o644)
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", "default", "--users",
                           str(users), "--out", str(tmp_path / "run")], cwd=REPO, capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "readable by others" in proc.stderr
    assert not (tmp_path / "run").exists()


def test_a_sigterm_inside_a_deferred_block_lands_at_its_end() -> None:
    script = (
        "import os, signal\n"
        "from orchestrator.errors import Terminated, exit_cleanly_on_sigterm, signals_deferred\n"
        "exit_cleanly_on_sigterm()\n"
        "done = []\n"
        "try:\n"
        "    with signals_deferred:\n"
        "        done.append('sent')\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        for _ in range(10000): pass  # the handler has run by now\n"
        "        done.append('counted')\n"
        "    done.append('after')\n"
        "except Terminated:\n"
        "    print(done)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.stdout.strip() == "['sent', 'counted']", proc.stderr
