"""Participants nobody here wrote take their place in a run: tests/conformance/conformance_leader.py
and conformance_agent.py, written from docs/WIRE.md alone (zenoh-python, numpy and the wire's JSON
Schemas; a ruff rule keeps them from importing the project), run as the leader and as agent-3, in
runs started by hand (docs/MULTIHOST.md) and as `cosim run --external` (the agent's by
`cosim conformance`). Each run equals `cosim reference` bit for bit, lossless and lossy, and a
participant that breaks the contract is named in one line, the run ending cleanly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.cli import main
from tests.helpers.cosim import REPO, cosim, make_trace
from tests.helpers.runs import cosim_argv, start_logged, wait_for_line

DURATION = "0.3"
TIMEOUT_S = 180.0  # generous: the machine is shared
LEADER = REPO / "tests" / "conformance" / "conformance_leader.py"
SCHEMAS = REPO / "orchestrator" / "bus" / "wire"

pytestmark = pytest.mark.usefixtures("fmus")


def run_with_foreign(tmp_path: Path, options: list[str], foreign: str = "leader",
                     foreign_argv: list[str] | None = None) -> tuple[int, str, Path, str]:
    """A run by hand (docs/MULTIHOST.md) with a conformance participant as ``foreign``; the
    orchestrator's exit code and output, the trace, and the foreign participant's output."""
    logs, creds, out = tmp_path / "logs", tmp_path / "creds", tmp_path / "run"
    logs.mkdir(parents=True)
    cosim("credentials", "default", "--out", str(creds))
    endpoint, run_id = f"tcp/127.0.0.1:{free_loopback_port()}", f"wire{os.getpid()}"
    common = ["default", "--run-id", run_id, "--duration", DURATION, *options]
    router = start_logged(cosim_argv("router", "--listen", endpoint, "--users", str(creds / "users"),
                                     "--record", str(out), *common), logs / "router.log")
    children: list[subprocess.Popen[bytes]] = []
    try:
        wait_for_line(logs / "router.log", "recording run", router)
        join = ["--endpoint", endpoint, "--run-id", run_id, "--password-file",
                str(creds / f"{foreign}.password"), "--schemas", str(SCHEMAS)]
        children.append(start_logged([*(foreign_argv or [sys.executable, str(LEADER)]), *join],
                                     logs / "foreign.log"))
        names = ["leader", *(f"agent-{i}" for i in range(1, 6))]
        for name in [name for name in names if name != foreign]:
            role = ["agent", "--id", name.split("-")[1]] if name.startswith("agent-") else [name]
            children.append(start_logged(cosim_argv(role[0], *common, *role[1:], "--endpoint", endpoint,
                                                    "--password-file", str(creds / f"{name}.password")),
                                         logs / f"{name}.log"))
        orchestrator = start_logged(cosim_argv("orchestrator", *common, "--endpoint", endpoint,
                                               "--password-file", str(creds / "orchestrator.password")),
                                    logs / "orchestrator.log")
        code = orchestrator.wait(timeout=TIMEOUT_S)
        if code == 0:  # a run that ended: everyone finishes on its own
            for child in children:
                child.wait(timeout=TIMEOUT_S)
            wait_for_line(logs / "router.log", "recorded:", router)  # the trace is finished
        # else the orchestrator ended at its start: a participant that joined the bus after it
        # had gone never saw it and waits its whole start timeout (95 s; seen under load), so
        # the rest are stopped below instead of waited for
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
            (logs / "foreign.log").read_text())


def run_with_foreign_leader(tmp_path: Path, options: list[str],
                            leader_options: list[str] = ()) -> tuple[int, str, Path, str]:
    return run_with_foreign(tmp_path, options, "leader", [sys.executable, str(LEADER), *leader_options])


def join_line(run: subprocess.Popen[str], role: str) -> tuple[str, str, str]:
    """(endpoint, run id, password file) from `cosim run --external ROLE`'s line."""
    assert run.stderr is not None
    line = ""
    while f"external {role}:" not in line:  # the run's first lines come before any step
        line = run.stderr.readline()
        assert line, "cosim run ended without saying how to join"
    words = line.split()
    return words[words.index("at") + 1], words[words.index("run") + 1], words[words.index("password") + 2]


def run_external(out: Path, role: str, participant: list[str], options: list[str] = (),
                 broken: bool = False) -> tuple[int, str, subprocess.CompletedProcess[str] | None]:
    """`cosim run default --external ROLE`, ``participant`` joining from its line (WIRE.md §7);
    the run's exit code and output, and the participant's outcome (None if ``broken``: one that
    broke the contract is stopped once the run is over, whatever it does then)."""
    run = subprocess.Popen(cosim_argv("run", "default", "--external", role, "--duration", DURATION,
                                      "--out", str(out), *options), cwd=REPO, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    joined = None
    try:
        endpoint, run_id, password = join_line(run, role)
        assert Path(password).stat().st_mode & 0o077 == 0  # readable by this user only
        joined = subprocess.Popen([*participant, "--endpoint", endpoint, "--run-id", run_id,
                                   "--password-file", password, "--schemas", str(SCHEMAS)],
                                  cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out_text, err_text = run.communicate(timeout=TIMEOUT_S)
        if broken:
            joined.kill()
        joined_out, joined_err = joined.communicate(timeout=TIMEOUT_S)
    finally:
        for proc in (run, joined):
            if proc is not None and proc.poll() is None:
                proc.kill()
    outcome = None if broken else subprocess.CompletedProcess(joined.args, joined.returncode,
                                                              joined_out, joined_err)
    return run.returncode, out_text + err_text, outcome


def assert_equals_reference(tmp_path: Path, trace: Path, options: list[str], role: str,
                            capsys: pytest.CaptureFixture[str]) -> None:
    """The trace equals `cosim reference`'s bit for bit, its recording is complete and the
    process table marks ``role`` external."""
    reference = make_trace(tmp_path / "ref", "reference", "default", "--duration", DURATION, *options)
    capsys.readouterr()
    assert main(["diff", str(trace), str(reference)]) == 0, capsys.readouterr().out
    assert "identical" in capsys.readouterr().out
    metadata = json.loads(cosim("inspect", "--json", str(trace)).stdout)["metadata"]
    assert metadata["recording"]["complete"], metadata["recording"]
    rows = {row["name"]: row for row in metadata["participants"]}
    assert rows[role]["external"] is True and rows[role]["process"] == role


@pytest.mark.parametrize("options", [[], ["--loss", "0.2"]], ids=["lossless", "lossy"])
def test_a_foreign_leader_gives_the_reference_bit_for_bit(tmp_path: Path, options: list[str],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, output, trace, leader = run_with_foreign_leader(tmp_path, options)
    assert code == 0, output + leader
    assert_equals_reference(tmp_path, trace, options, "leader", capsys)


def test_a_foreign_leader_of_another_wire_version_is_named(tmp_path: Path) -> None:
    code, output, _trace, leader = run_with_foreign_leader(tmp_path, [], ["--wire", "2"])
    assert code != 0, output
    assert "leader speaks wire version 2, the orchestrator wire version 1" in output, output


def test_cosim_run_external_leader_waits_for_the_foreign_one_and_marks_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`cosim run --external leader` starts everyone else, says how to join, and waits: the
    conformance leader joins from that line alone, and the run equals the reference."""
    code, output, leader = run_external(tmp_path / "run", "leader", [sys.executable, str(LEADER)])
    assert leader.returncode == 0, leader.stderr
    assert code == 0, output
    assert_equals_reference(tmp_path, tmp_path / "run" / "trace.mcap", [], "leader", capsys)


AGENT = REPO / "tests" / "conformance" / "conformance_agent.py"
# lossy with jitter: the links' every draw (loss, then the jitter's bounded integers) is used
LOSSY = ["--loss", "0.2", "--set", "links.default.jitter=2"]


def conform_agent_3(out: Path, *options: str) -> subprocess.CompletedProcess[str]:
    """`cosim conformance agent-3` (lossless only) of the foreign agent, its line's endpoint, run
    id, password file and schemas filled in (docs/WIRE.md §7); it must have passed (exit 0)."""
    done = cosim("conformance", "agent-3", "--loss", "0", *options, "--out", str(out),
                 "--", sys.executable, str(AGENT), "--id", "3", "--endpoint", "{endpoint}",
                 "--run-id", "{run_id}", "--password-file", "{password_file}", "--schemas", "{schemas}",
                 check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def test_a_foreign_agent_as_external_agent_3_gives_the_reference_bit_for_bit(tmp_path: Path) -> None:
    """tests/conformance/conformance_agent.py, written from docs/WIRE.md and docs/PROTOCOL.md
    alone, joins `cosim run --external agent-3` from its line: the run equals the reference.
    Run by `cosim conformance`, which starts it with the line's endpoint, run id and password
    file filled in (docs/WIRE.md §7); its verdict is checked here with `cosim diff` too."""
    out = tmp_path / "conformance"
    done = conform_agent_3(out, "--duration", DURATION)
    lines = done.stdout.splitlines()
    assert "PASS lossless: the trace equals cosim reference's bit for bit" in lines, done.stdout
    assert lines[-1] == "agent-3: 5 of 5 checks passed", done.stdout
    trace, reference = out / "lossless" / "run" / "trace.mcap", out / "lossless" / "reference" / "trace.mcap"
    compared = cosim("diff", str(trace), str(reference), check=False)
    assert compared.returncode == 0 and "identical" in compared.stdout, compared.stdout
    rows = json.loads(cosim("inspect", "--json", str(trace)).stdout)["metadata"]["participants"]
    assert {row["name"]: row.get("external") for row in rows}["agent-3"] is True


def test_a_foreign_agent_in_a_run_of_sampled_gains_gives_the_reference_bit_for_bit(tmp_path: Path) -> None:
    """control.gains = "sampled": the run's c, λ and Π come from a search the foreign agent does
    not do; it takes them from the orchestrator's scenario (control.resolved.*, docs/WIRE.md
    §5.1) and the run still equals the reference. Before they were there, it had to refuse."""
    done = conform_agent_3(tmp_path / "conformance", "--duration", "0.5",
                           "--set", "control.gains=sampled", "--set", "simulation.step=0.005")
    lines = done.stdout.splitlines()
    assert "PASS lossless: the trace equals cosim reference's bit for bit" in lines, done.stdout
    assert lines[-1] == "agent-3: 5 of 5 checks passed", done.stdout


def test_cosim_conformance_says_what_a_participant_broke(tmp_path: Path) -> None:
    """A participant that breaks the contract fails the check it broke, named by the run's line;
    exit 1. Bad input is one line, exit 2."""
    done = cosim("conformance", "agent-3", "--loss", "0", "--duration", "0.2", "--out", str(tmp_path),
                 "--", sys.executable, str(AGENT), "--id", "3", "--break", "step", check=False)
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("FAIL lossless: agent-3 joined and kept the contract to the end of the "
                               "run: cosim run: orchestrator exited with code 1: cosim orchestrator: agent 3 "
                               "broke the wire contract at step 5: it sent a control for step 12"), lines
    assert lines[-1].startswith("agent-3: 1 of 2 checks passed"), lines
    bad = cosim("conformance", "agent-x", "--", sys.executable, check=False)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr == "cosim conformance: agent-x: not a role (leader, or agent-<i>)\n"
    # a follower the scenario does not have: named as this command's role, among the roles it checks
    absent = cosim("conformance", "agent-7", "--", sys.executable, check=False)
    assert absent.returncode == 2, absent.stderr
    assert absent.stderr == ("cosim conformance: agent-7: not a role of this run; one of leader, "
                             "agent-1..agent-5\n")


def test_a_foreign_agent_in_a_lossy_run_by_hand_gives_the_reference_bit_for_bit(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same agent in a run started by hand (docs/MULTIHOST.md), its links lossy and
    jittered: each of its draws is the reference's."""
    code, output, trace, agent = run_with_foreign(tmp_path, LOSSY, "agent-3",
                                                  [sys.executable, str(AGENT), "--id", "3"])
    assert code == 0, output + agent
    assert_equals_reference(tmp_path, trace, LOSSY, "agent-3", capsys)


def test_cosim_run_refuses_an_external_role_it_does_not_have() -> None:
    done = cosim("run", "default", "--external", "agent-9", "--duration", DURATION, check=False)
    assert done.returncode == 2
    assert done.stderr.strip() == ("cosim run: --external agent-9: not a role of this run; one of "
                                   "leader, agent-1..agent-5, plant-1..plant-5 (a device)")


# what the orchestrator's line says of each break of tests/conformance/conformance_agent.py
# --break KIND (at step 5, the step deadline 2 s: short, yet above what a loaded machine stalls)
BREAKS = {
    "field": "agent 3 broke the wire contract at step 5: its control has no u (a finite number)",
    "step": "agent 3 broke the wire contract at step 5: it sent a control for step 12",
    "late": "agent 3 lost: no control for step 5 within the 2 s step deadline",
    "silent": "agent 3 lost: no control for step 5 within the 2 s step deadline",
    "run-id": "startup: agent-3 joined run default-other, not run default: its run id is wrong",
    "wire": "startup: agent-3 speaks wire version 2, the orchestrator wire version 1",
}


@pytest.mark.parametrize("kind", list(BREAKS))
def test_a_foreign_agent_that_breaks_the_contract_is_named_and_the_run_ends_cleanly(
        tmp_path: Path, kind: str) -> None:
    """A wrong field, a wrong step, late, silent, another run's id, another wire version: the
    orchestrator names agent 3 and what it broke in one line, ends the run at that step (or
    before step 0), and the trace and the summary are written."""
    out = tmp_path / "run"
    code, output, _ = run_external(
        out, "agent-3", [sys.executable, str(AGENT), "--id", "3", "--break", kind, "--break-step", "5"],
        ["--duration", "0.2", "--set", "simulation.step_deadline=2",
         "--set", "simulation.join_timeout=30"], broken=True)
    assert code == 1, output
    lines = [line for line in output.splitlines() if BREAKS[kind] in line]
    assert lines and lines[-1].startswith("cosim run: orchestrator exited with code 1: "), output
    summary = json.loads((out / "summary.json").read_text())
    # the run stopped at the broken step (or before step 0), not at its end
    assert summary["steps"] == (0 if kind in ("run-id", "wire") else 6), summary
    assert (out / "trace.mcap").is_file() and not (out / "trace.partial.mcap").exists()
