"""Faults injected into real runs: each ends in one clear sentence, no process left, a readable trace."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_DIVERGED
from orchestrator.trace.reader import TraceContents, iter_messages, read_metadata
from tests.helpers.cosim import cosim, pid_alive, plant_states, summary
from tests.helpers.runs import finish, start_run, wait_until_stepping


def events(trace: Path) -> list[dict]:
    return [m for topic, m in iter_messages(trace, TraceContents()) if "/events/" in topic]


def assert_all_gone(pids: dict[str, int], within: float) -> None:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline and any(pid_alive(p) for p in pids.values()):
        time.sleep(0.1)
    assert [n for n, p in pids.items() if pid_alive(p)] == []


def test_agent_killed_aborts_naming_it_detected_by_liveliness(tmp_path: Path, fmus: Path) -> None:
    proc = start_run(tmp_path / "run", "fault-kill-abort")
    pids = wait_until_stepping(tmp_path / "run", "fault-kill-abort")
    killed_at = time.time()
    os.kill(pids["agent-3"], signal.SIGKILL)
    code, err = finish(proc)
    assert code == 1
    assert "agent 3 lost" in err.strip().splitlines()[-1]
    lost = [e for e in events(tmp_path / "run" / "trace.mcap") if e["kind"] == "agent_lost"]
    assert len(lost) == 1 and lost[0]["agent"] == 3
    assert "liveliness" in lost[0]["message"]
    assert lost[0]["wall_time"] - killed_at < 1.0  # noticed within 1 s, not by the 5 s deadline
    assert_all_gone(pids, within=1.0)


@pytest.mark.parametrize("policy", ["hold", "zero"])
def test_agent_killed_with_policy_continues(tmp_path: Path, fmus: Path, policy: str) -> None:
    run_id = f"fault-kill-{policy}"
    proc = start_run(tmp_path / "run", run_id, "--set", f"simulation.on_agent_loss={policy}",
                     duration="4")
    pids = wait_until_stepping(tmp_path / "run", run_id)
    os.kill(pids["agent-2"], signal.SIGKILL)
    code, err = finish(proc, timeout=120)
    assert code == 0, err
    assert "agent-2 lost" in err
    result = summary(tmp_path / "run")
    assert result["lost_agents"] == ["agent-2"]
    assert result["steps"] == 4000  # the run went on to its end
    assert result["recording"]["complete"] is True
    assert result["recording"]["lost_publishers"] == ["agent-2"]
    controls = [m for topic, m in iter_messages(tmp_path / "run" / "trace.mcap", TraceContents())
                if topic.endswith("/agent/3/control")]
    # agent 3 receives from agent 2: after the loss it holds 2's last state, so that link's age grows
    ages = [d["age"] for m in controls for d in m["links"] if d["from"] == 2 and "age" in d]
    assert ages[-1] > 1000
    assert_all_gone(pids, within=1.0)


def test_hung_agent_is_caught_by_the_step_deadline(tmp_path: Path, fmus: Path) -> None:
    proc = start_run(tmp_path / "run", "fault-stop", "--set", "simulation.step_deadline=1.0")
    pids = wait_until_stepping(tmp_path / "run", "fault-stop")
    os.kill(pids["agent-4"], signal.SIGSTOP)
    code, err = finish(proc)
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert "agent 4" in last and "deadline" in last
    assert_all_gone(pids, within=6.0)


@pytest.mark.parametrize("victim", ["orchestrator", "leader"])
def test_core_process_killed_everyone_exits(tmp_path: Path, fmus: Path, victim: str) -> None:
    run_id = f"fault-{victim}"
    proc = start_run(tmp_path / "run", run_id)
    pids = wait_until_stepping(tmp_path / "run", run_id)
    os.kill(pids[victim], signal.SIGKILL)
    others = {n: p for n, p in pids.items() if n != victim and n != "run"}
    assert_all_gone(others, within=5.0)
    code, err = finish(proc)
    assert code == 1
    assert victim in err.strip().splitlines()[-1]
    # the trace is readable up to the kill
    contents = TraceContents()
    states = plant_states(tmp_path / "run" / "trace.mcap")
    last = max(step for (_node, step) in states)
    assert last > 50
    assert set(states) >= {(i, s) for i in range(1, 6) for s in range(last - 20)}  # no holes
    list(iter_messages(tmp_path / "run" / "trace.mcap", contents))
    assert not contents.truncated


def test_launcher_killed_with_its_router_and_recorder_everyone_exits(tmp_path: Path, fmus: Path) -> None:
    """The recorder runs inside `cosim run`, on the router's own session: killing that process
    takes the router and the recorder with it. Every child must still exit by itself, and the
    trace, cut short, stays readable up to its last complete chunk: under its temporary name,
    trace.partial.mcap, since nobody was left to put it in place (docs/TRACES.md)."""
    run_id = "fault-launcher"
    proc = start_run(tmp_path / "run", run_id)
    pids = wait_until_stepping(tmp_path / "run", run_id)
    os.kill(pids["run"], signal.SIGKILL)
    proc.communicate(timeout=10)
    assert_all_gone({n: p for n, p in pids.items() if n != "run"}, within=15.0)
    contents = TraceContents()
    messages = list(iter_messages(tmp_path / "run" / "trace.partial.mcap", contents))
    assert contents.truncated and len(messages) > 1000
    assert not (tmp_path / "run" / "trace.mcap").exists()


@pytest.mark.parametrize(("sig", "expected"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_run_stops_everything_and_finishes_the_trace(
    tmp_path: Path, fmus: Path, sig: int, expected: int
) -> None:
    run_id = f"fault-sig{sig}"
    proc = start_run(tmp_path / "run", run_id)
    pids = wait_until_stepping(tmp_path / "run", run_id)
    proc.send_signal(sig)
    code, _err = finish(proc)
    assert code == expected
    assert_all_gone(pids, within=1.0)
    meta = read_metadata(tmp_path / "run" / "trace.mcap")  # via the summary index: file finished
    assert meta["end"]["ok"] is False
    # every message sent was counted and recorded: a SIGTERM between a put and its count made
    # about half of such runs report one message more recorded than published
    assert meta["recording"]["complete"] is True, meta["recording"]
    assert (tmp_path / "run" / "summary.json").exists()


def test_unstable_gains_stop_within_one_step_naming_the_agent(tmp_path: Path, fmus: Path) -> None:
    # c = 1e308: u is infinite at step 0 (agents.node.NumericalFault): the run diverged; deliberately
    # unstable, so past the sampling check (docs/PROTOCOL.md §7), which would refuse it
    proc = start_run(tmp_path / "run", "fault-nan", "--set", "control.c=1e308",
                     "--set", "simulation.sampling_check=off", duration="5")
    code, err = finish(proc, timeout=120)
    assert code == EXIT_DIVERGED
    last = err.strip().splitlines()[-1]
    # every agent's u is infinite at step 0 (its sign that of its errors); which agent's report
    # reaches the orchestrator first is a race between processes, so any of them may be named
    assert re.match(r"cosim run: diverged at step 0 \(t = 0 s\): agent [1-5]'s control u = -?inf "
                    r"is not finite", last), last
    assert "likely cause" in last
    errors = [e for e in events(tmp_path / "run" / "trace.mcap") if e["kind"] == "numerical"]
    assert errors
    fault_step = errors[0]["step"]
    # the trace is kept up to that step, and the lockstep did not go past it
    steps = {step for (_node, step) in plant_states(tmp_path / "run" / "trace.mcap")}
    assert max(steps) <= fault_step
    assert max(steps) >= fault_step - 1
    # issue 24 item 5: each fault line of inspect shows its time (an agent's numerical fault
    # is sent with its step only; it read `t=- [error] agent-3 numerical ...`)
    report = cosim("inspect", str(tmp_path / "run" / "trace.mcap")).stdout
    lines = [line for line in report.splitlines() if "[error]" in line and "numerical" in line]
    assert lines and all(re.match(r"\s+t=\d", line) for line in lines), lines
