"""The co-simulation as users run it: real processes, a real Zenoh bus, real MCAP traces."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.trace.metrics import trace_metrics
from orchestrator.trace.reader import read_metadata
from tests.helpers.cosim import THREE_FOLLOWERS, cosim, pid_alive, plant_states, summary, write_scenario


@pytest.fixture(scope="module")
def three_run(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    tmp = tmp_path_factory.mktemp("three")
    scenario = write_scenario(tmp / "three.toml", THREE_FOLLOWERS)
    cosim("run", str(scenario), "--out", str(tmp / "run"))
    return tmp / "run"


def test_three_followers_synchronise_one_process_per_agent(three_run: Path) -> None:
    result = summary(three_run)
    assert result["recording"]["complete"] is True
    participants = read_metadata(three_run / "trace.mcap")["participants"]
    agents = [p for p in participants if p["name"].startswith("agent-")]
    assert sorted(p["name"] for p in agents) == ["agent-1", "agent-2", "agent-3"]
    pids = {p["pid"] for p in participants}
    assert len(pids) == len(participants) == 6  # 3 agents, leader, orchestrator, recorder (in the launcher)
    metrics, _ = trace_metrics(three_run / "trace.mcap", t_from=2.0)
    # over t in [2, 3] s, after starting up to 0.3 rad and 1 rad/s away from the leader
    assert metrics["last_5s"]["max_abs_q_error"] < 0.01
    assert metrics["last_5s"]["max_abs_qd_error"] < 0.02


def test_every_process_is_gone_after_a_run(three_run: Path) -> None:
    pids = summary(three_run)["pids"]
    assert len(pids) == 5  # 3 agents, leader, orchestrator: the recorder lives in the launcher
    assert [name for name, pid in pids.items() if pid_alive(pid)] == []


@pytest.mark.parametrize("loss", [None, 0.2])
def test_distributed_run_equals_reference_bit_for_bit(tmp_path: Path, fmus: Path, loss: float | None) -> None:
    extra = ["--duration", "1", "--seed", "3"]
    if loss is not None:
        extra += ["--set", f"links.default.p={loss}"]
    cosim("reference", "default", *extra, "--out", str(tmp_path / "ref"))
    cosim("run", "default", *extra, "--out", str(tmp_path / "run"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    distributed = plant_states(tmp_path / "run" / "trace.mcap")
    assert len(reference) == 5 * 1000
    assert distributed == reference  # exact float equality at every step and node
    if loss is not None:
        links = summary(tmp_path / "run")["links"]
        assert summary(tmp_path / "ref")["links"] == links
        dropped = sum(edge["dropped"] for edge in links.values())
        assert dropped > 0


def test_a_paced_run_with_its_warm_up_step_equals_reference_bit_for_bit(tmp_path: Path, fmus: Path) -> None:
    """--realtime's step 0 is the warm-up (orchestrator/run/pacing.py): the run's own messages,
    so the trace is the reference's, whatever the pacing and the frozen collector do."""
    extra = ["--duration", "0.3", "--seed", "3", "--set", "links.default.p=0.2"]
    cosim("reference", "default", *extra, "--out", str(tmp_path / "ref"))
    cosim("run", "default", *extra, "--realtime", "--out", str(tmp_path / "run"))
    assert plant_states(tmp_path / "run" / "trace.mcap") == plant_states(tmp_path / "ref" / "trace.mcap")
    realtime = summary(tmp_path / "run")["realtime"]
    assert realtime["first_100"]["steps"] == 100 and realtime["after_100"]["steps"] == 199
    participants = read_metadata(tmp_path / "run" / "trace.mcap")["participants"]
    assert {p["gc"]["policy"] for p in participants} == {"frozen"}


def test_two_lossy_runs_with_one_seed_are_identical_and_run_at_once(tmp_path: Path, fmus: Path) -> None:
    """Two runs started together on one machine: same seed, same trace; no cross-talk."""
    import subprocess
    import sys

    from tests.helpers.cosim import REPO

    procs = [
        subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", "1",
                          "--loss", "0.2", "--seed", "5", "--out", str(tmp_path / name)],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name in ("a", "b")
    ]
    for proc in procs:
        _out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-2000:]
    a, b = (plant_states(tmp_path / name / "trace.mcap") for name in ("a", "b"))
    assert a == b
    for name in ("a", "b"):
        recording = summary(tmp_path / name)["recording"]
        # both runs use the same run id: a message of the other run would make the counts differ
        assert recording["complete"] is True
        assert recording["recorded"] == recording["published"]


def _peer_links(trace: Path) -> dict[str, int | None]:
    """Each process's direct links to other peers at step 0 (0: a client of the router)."""
    return {p["name"]: p.get("peer_links_at_step0") for p in read_metadata(trace)["participants"]
            if p["name"] != "recorder"}


def test_realtime_mode_is_paced_and_reports_lateness(tmp_path: Path, fmus: Path) -> None:
    """--realtime also makes the processes a peer mesh by default (docs/REALTIME.md)."""
    done = cosim("run", "default", "--duration", "0.5", "--realtime", "--out", str(tmp_path / "rt"))
    assert "the processes are a peer mesh" in done.stderr, done.stderr
    links = _peer_links(tmp_path / "rt" / "trace.mcap")
    # at step 0 the orchestrator, whose sources are everyone, was linked to the 6 others, and
    # everyone to at least it (tests/system/test_mesh.py)
    assert links["orchestrator"] == 6 and min(links.values()) >= 1, links
    realtime = summary(tmp_path / "rt")["realtime"]
    assert set(realtime) == {"kept", "policy", "period_ms", "rtf", "overruns", "deadline_misses",
                             "first_overrun_step", "first_overrun_late_ms", "skipped_ms",
                             "lateness_p50_ms", "lateness_p99_ms", "lateness_p999_ms",
                             "lateness_max_ms", "warmup_step_ms", "first_100", "after_100", "stalls"}
    assert realtime["policy"] == "warn" and realtime["period_ms"] == 1.0
    assert realtime["kept"] == (realtime["overruns"] == 0)
    # paced to the wall clock: never faster than real time
    assert 0 < realtime["rtf"] <= 1.01
    assert realtime["lateness_p50_ms"] <= realtime["lateness_p99_ms"] <= realtime["lateness_max_ms"]


def test_a_realtime_run_through_the_router_with_no_mesh(tmp_path: Path, fmus: Path) -> None:
    done = cosim("run", "default", "--duration", "0.2", "--realtime", "--no-mesh",
                 "--out", str(tmp_path / "rt"))
    assert "peer mesh" not in done.stderr, done.stderr
    assert set(_peer_links(tmp_path / "rt" / "trace.mcap").values()) == {0}
    assert summary(tmp_path / "rt")["realtime"]["period_ms"] == 1.0


# 20 kHz: no machine keeps that over a bus whose round trip alone is hundreds of microseconds
IMPOSSIBLE_PERIOD = ["--set", "simulation.step=5e-05"]


def test_realtime_abort_stops_at_the_first_overrun_with_one_line(tmp_path: Path, fmus: Path) -> None:
    proc = cosim("run", "default", "--duration", "0.5", *IMPOSSIBLE_PERIOD, "--realtime",
                 "--realtime-policy", "abort", "--out", str(tmp_path / "rt"), check=False)
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "real time lost at step" in last and "--realtime-policy abort" in last, proc.stderr
    realtime = summary(tmp_path / "rt")["realtime"]
    assert realtime["kept"] is False and realtime["overruns"] == 1
    assert summary(tmp_path / "rt")["steps"] < 10_000


@pytest.mark.parametrize("policy", ["warn", "skip"])
def test_realtime_lost_is_said_on_the_console_and_in_the_summary(tmp_path: Path, fmus: Path,
                                                                 policy: str) -> None:
    proc = cosim("run", "default", "--duration", "0.02", *IMPOSSIBLE_PERIOD, "--realtime",
                 "--realtime-policy", policy, "--out", str(tmp_path / "rt"))
    assert "orchestrator: warning: real time lost at step" in proc.stderr, proc.stderr
    assert "real time: LOST from step" in proc.stdout, proc.stdout
    realtime = summary(tmp_path / "rt")["realtime"]
    assert realtime["kept"] is False and realtime["overruns"] >= 1
    assert realtime["policy"] == policy
    # skip moves the schedule on by the time lost; warn keeps it and catches up
    assert (realtime["skipped_ms"] > 0) == (policy == "skip")
