"""A participant nobody here wrote takes its place in a run: tests/conformance/conformance_leader.py,
written from docs/WIRE.md alone (plain zenoh-python and the wire's JSON Schemas; a ruff rule
keeps it from importing the project), runs as the leader of a run started by hand as docs/MULTIHOST.md
says. The run equals `cosim reference` bit for bit, lossless and lossy,
and a leader that breaks the contract is named in one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.cli import main
from tests.helpers.cosim import REPO, cosim, make_trace

DURATION = "0.3"
TIMEOUT_S = 180.0  # generous: the machine is shared
LEADER = REPO / "tests" / "conformance" / "conformance_leader.py"
SCHEMAS = REPO / "orchestrator" / "bus" / "wire"

pytestmark = pytest.mark.usefixtures("fmus")


def _start(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(argv, cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _cosim(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


def _wait_for_line(log: Path, text: str, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"{text!r} not in {log}"
        time.sleep(0.1)


def run_with_foreign_leader(tmp_path: Path, options: list[str],
                            leader_options: list[str] = ()) -> tuple[int, str, Path, str]:
    """A run by hand with the conformance leader; the orchestrator's exit code and output, the
    trace, and the leader's output."""
    logs, creds, out = tmp_path / "logs", tmp_path / "creds", tmp_path / "run"
    logs.mkdir(parents=True)
    cosim("credentials", "default", "--out", str(creds))
    endpoint, run_id = f"tcp/127.0.0.1:{free_loopback_port()}", f"wire{os.getpid()}"
    common = ["default", "--run-id", run_id, "--duration", DURATION, *options]
    router = _start(_cosim("router", "--listen", endpoint, "--users", str(creds / "users"),
                           "--record", str(out), *common), logs / "router.log")
    children: list[subprocess.Popen[bytes]] = []
    try:
        _wait_for_line(logs / "router.log", "recording run", router)
        children.append(_start([sys.executable, str(LEADER), "--endpoint", endpoint, "--run-id", run_id,
                                "--password-file", str(creds / "leader.password"),
                                "--schemas", str(SCHEMAS), *leader_options], logs / "leader.log"))
        for i in range(1, 6):
            children.append(_start(_cosim("agent", *common, "--id", str(i), "--endpoint", endpoint,
                                          "--password-file", str(creds / f"agent-{i}.password")),
                                   logs / f"agent-{i}.log"))
        orchestrator = _start(_cosim("orchestrator", *common, "--endpoint", endpoint,
                                     "--password-file", str(creds / "orchestrator.password")),
                              logs / "orchestrator.log")
        code = orchestrator.wait(timeout=TIMEOUT_S)
        for child in children:
            child.wait(timeout=TIMEOUT_S)
        if code == 0:
            _wait_for_line(logs / "router.log", "recorded:", router)  # the trace is finished
    finally:
        for proc in [*children, router]:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in [*children, router]:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    return (code, (logs / "orchestrator.log").read_text(), out / "trace.mcap",
            (logs / "leader.log").read_text())


@pytest.mark.parametrize("options", [[], ["--loss", "0.2"]], ids=["lossless", "lossy"])
def test_a_foreign_leader_gives_the_reference_bit_for_bit(tmp_path: Path, options: list[str],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, output, trace, leader = run_with_foreign_leader(tmp_path, options)
    assert code == 0, output + leader
    reference = make_trace(tmp_path / "ref", "reference", "default", "--duration", DURATION, *options)
    capsys.readouterr()
    assert main(["diff", str(trace), str(reference)]) == 0, capsys.readouterr().out
    assert "identical" in capsys.readouterr().out
    # its counts reached the recorder and agree with what was recorded; the process table
    # has its row, marked external as it said
    metadata = json.loads(cosim("inspect", "--json", str(trace)).stdout)["metadata"]
    assert metadata["recording"]["complete"], metadata["recording"]
    rows = {row["name"]: row for row in metadata["participants"]}
    assert rows["leader"]["external"] is True and rows["leader"]["process"] == "leader"


def test_a_foreign_leader_of_another_wire_version_is_named(tmp_path: Path) -> None:
    code, output, _trace, leader = run_with_foreign_leader(tmp_path, [], ["--wire", "2"])
    assert code != 0, output
    assert "leader speaks wire version 2, the orchestrator wire version 1" in output, output


def test_cosim_run_external_leader_waits_for_the_foreign_one_and_marks_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`cosim run --external leader` starts everyone else, says how to join, and waits: the
    conformance leader joins from that line alone, and the run equals the reference."""
    out = tmp_path / "run"
    run = subprocess.Popen(_cosim("run", "default", "--external", "leader", "--duration", DURATION,
                                  "--out", str(out)), cwd=REPO, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        assert run.stderr is not None
        line = ""
        while "external leader:" not in line:  # the run's first lines come before any step
            line = run.stderr.readline()
            assert line, "cosim run ended without saying how to join"
        words = line.split()
        endpoint = words[words.index("at") + 1]
        run_id = words[words.index("run") + 1]
        password = words[words.index("password") + 2]
        assert Path(password).stat().st_mode & 0o077 == 0  # readable by this user only
        leader = subprocess.run([sys.executable, str(LEADER), "--endpoint", endpoint, "--run-id", run_id,
                                 "--password-file", password, "--schemas", str(SCHEMAS)],
                                cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S)
        assert leader.returncode == 0, leader.stderr
        assert run.wait(timeout=TIMEOUT_S) == 0, run.stderr.read()
    finally:
        if run.poll() is None:
            run.kill()
    reference = make_trace(tmp_path / "ref", "reference", "default", "--duration", DURATION)
    capsys.readouterr()
    assert main(["diff", str(out / "trace.mcap"), str(reference)]) == 0
    metadata = json.loads(cosim("inspect", "--json", str(out / "trace.mcap")).stdout)["metadata"]
    assert metadata["recording"]["complete"]
    assert {row["name"]: row.get("external") for row in metadata["participants"]}["leader"] is True


def test_cosim_run_refuses_an_external_role_it_does_not_have() -> None:
    done = cosim("run", "default", "--external", "agent-9", "--duration", DURATION, check=False)
    assert done.returncode == 2
    assert done.stderr.strip() == ("cosim run: --external agent-9: not a role of this run; one of "
                                   "leader, agent-1..agent-5, plant-1..plant-5 (a device)")
