"""Every participant of a run started by hand runs the scenario the others run.

Started as docs/MULTIHOST.md says, here on loopback: `cosim credentials`, then
`cosim router --users --record`, the leader, five agents and the orchestrator, each with its
own password file and the same options, but for one process. Each resolves its scenario from
its own command line; the step −1 handshake compares them, so a process given other options is
named, with the key that differs, before step 0, and nothing of a step is recorded.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.trace.reader import TraceContents, iter_messages
from tests.helpers.cosim import cosim, plant_states
from tests.helpers.runs import cosim_argv, start_logged, wait_for_line

DURATION = "0.2"
LOSS = ["--loss", "0.1"]
TIMEOUT_S = 180.0  # generous: the machine is shared


def _start(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    return start_logged(cosim_argv(*argv), log)


def run_by_hand(tmp_path: Path, odd_one: str | None) -> tuple[int, str, Path]:
    """Every process with --loss 0.1 but ``odd_one``; the orchestrator's exit code and output,
    and the trace."""
    logs, creds, out = tmp_path / "logs", tmp_path / "creds", tmp_path / "run"
    logs.mkdir(parents=True)
    cosim("credentials", "default", "--out", str(creds))
    endpoint, run_id = f"tcp/127.0.0.1:{free_loopback_port()}", f"agree{os.getpid()}"
    common = ["default", "--run-id", run_id, "--duration", DURATION]

    def options(name: str) -> list[str]:
        return [] if name == odd_one else LOSS

    router = _start(["router", "--listen", endpoint, "--users", str(creds / "users"), "--record",
                     str(out), *common, *options("recorder")], logs / "router.log")
    children: list[subprocess.Popen[bytes]] = []
    try:
        wait_for_line(logs / "router.log", "recording run", router)
        names = ["leader", *(f"agent-{i}" for i in range(1, 6))]
        for name in names:
            role = ["agent", "--id", name.split("-")[1]] if name.startswith("agent-") else [name]
            children.append(_start([role[0], *common, *role[1:], "--endpoint", endpoint,
                                    *options(name), "--password-file", str(creds / f"{name}.password")],
                                   logs / f"{name}.log"))
        orchestrator = _start(["orchestrator", *common, "--endpoint", endpoint, *options("orchestrator"),
                               "--password-file", str(creds / "orchestrator.password")],
                              logs / "orchestrator.log")
        code = orchestrator.wait(timeout=TIMEOUT_S)
        for child in children:
            child.wait(timeout=TIMEOUT_S)
        wait_for_line(logs / "router.log", "recorded:", router)  # the trace is finished
    finally:
        for proc in [*children, router]:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in [*children, router]:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    return code, (logs / "orchestrator.log").read_text(errors="replace"), out / "trace.mcap"


@pytest.mark.parametrize("odd_one", ["agent-3", "recorder"])
def test_a_process_given_other_options_is_named_before_step_0(tmp_path: Path, fmus: Path,
                                                             odd_one: str) -> None:
    code, said, trace = run_by_hand(tmp_path, odd_one)
    assert code == 1
    verdicts = [line for line in said.splitlines() if line.startswith("cosim orchestrator:")]
    assert verdicts == [
        f"cosim orchestrator: startup: {odd_one} resolved another scenario than the orchestrator: "
        "links.default.p = 0.0 there, 0.1 here; start every process with the same scenario and "
        "options"], said
    # refused before step 0: no clock tick and no plant state was published, so none recorded
    topics = {topic.split("/", 2)[2] for topic, _ in iter_messages(trace, TraceContents())}
    assert "clock" not in topics and not any(topic.startswith("plant/") for topic in topics), topics


def test_processes_given_the_same_options_run_and_equal_the_reference(tmp_path: Path,
                                                                      fmus: Path) -> None:
    code, said, trace = run_by_hand(tmp_path / "hand", None)
    assert code == 0, said
    cosim("reference", "default", "--duration", DURATION, *LOSS, "--out", str(tmp_path / "ref"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 5 * 200
    assert plant_states(trace) == reference  # the handshake's hellos left the steps untouched
