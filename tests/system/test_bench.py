"""`cosim bench`'s lockstep runs, each kind once, short: the full run, its ceiling (the bare
run, whose recorder counts instead of writing) and the levers' variants all complete.
The bench itself takes half an hour (`make bench`); nothing here is timed."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from orchestrator.bench.runs import BenchRunFailed, lockstep, ring_with_chords
from orchestrator.bus.faults import ENV

STEPS = 60


@pytest.fixture(scope="module")
def ring5(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    path = tmp_path_factory.mktemp("bench") / "ring5.toml"
    path.write_text(ring_with_chords(5))
    return path


@pytest.mark.parametrize("variant", [
    {"recorder": "router"},
    {"recorder": "router", "bare": True},  # the ceiling: stand-in plants, agents and recorder
    {"recorder": None, "bare": True},
    {"recorder": "process"},
    {"recorder": "router", "mesh": True},
], ids=["full", "ceiling", "ceiling-no-recorder", "recorder-process", "mesh"])
def test_each_kind_of_bench_run_completes(ring5: Path, tmp_path: Path, variant: dict) -> None:
    result = lockstep(ring5, STEPS, tmp_path, **variant)
    assert result["steps"] == STEPS and result["steps_per_s"] > 0
    assert result["record"] == (variant["recorder"] is not None)


def test_a_run_without_truth_messages_completes(tmp_path: Path, fmus: Path) -> None:
    """The 'truth values off the bus' lever: the plants' map has no truth output."""
    scenario = tmp_path / "ring5-no-truth.toml"
    scenario.write_text(ring_with_chords(5, truth=False))
    assert "truth" not in scenario.read_text().split("[plants.default]")[1]
    assert lockstep(scenario, STEPS, tmp_path)["steps"] == STEPS


def test_the_real_time_probe_runs_slow_periods_with_the_gains_chosen_for_them(
        ring5: Path, tmp_path: Path) -> None:
    """At 10 ms the scenario's own gains are refused by the sampling check; the probe's are
    those of control.gains = "sampled", which pass it, and the paced run completes."""
    from orchestrator.bench.runs import gains_for_period
    from orchestrator.scenario import load
    from orchestrator.scenario.sampling import sampling_report

    at_10ms = ["simulation.step=0.01"]
    assert not sampling_report(load(str(ring5), at_10ms)).stable
    chosen = gains_for_period(ring5, 0.01)
    assert [kv.split("=")[0] for kv in chosen] == ["control.c", "control.lambda", "control.adaptation_gain"]
    assert sampling_report(load(str(ring5), [*at_10ms, *chosen])).stable
    result = lockstep(ring5, STEPS, tmp_path, period=0.01)
    assert result["steps"] == STEPS


@pytest.mark.parametrize("variant", [{"recorder": "router"}, {"recorder": "process"}],
                         ids=["recorder-in-launcher", "recorder-process"])
def test_the_cpu_budget_names_every_process_and_adds_up(ring5: Path, tmp_path: Path,
                                                         variant: dict) -> None:
    """CPU µs per step of each process while it steps, read from /proc: every process of the run
    has a positive figure, and they sum to the total."""
    result = lockstep(ring5, 200, tmp_path, **variant)
    cpu = result["cpu_us_per_step"]
    expected = {"launcher", "orchestrator", "leader", *(f"agent-{i}" for i in range(1, 6)),
                *(["recorder"] if variant["recorder"] == "process" else [])}
    assert set(cpu) == expected | {"total"}
    assert all(cpu[name] is not None and cpu[name] > 0 for name in expected), cpu
    assert cpu["total"] == pytest.approx(sum(cpu[name] for name in expected))


def test_a_failed_run_names_how_its_process_ended_and_keeps_the_logs(
        ring5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The bench's runs live in a temporary folder: a failed one's logs were removed with it, and
    its line said only what the orchestrator saw ("agent 2 lost: its liveliness token vanished")."""
    monkeypatch.setenv(ENV, "agent-2:100")  # agent 2 raises at its 100th message (bus/faults.py)
    with pytest.raises(BenchRunFailed) as failed:
        lockstep(ring5, STEPS, tmp_path)
    line = str(failed.value)
    assert "agent-2 exited with code 1: orchestrator.bus.faults.InjectedFault: agent-2: fault" in line
    kept = Path(line.rsplit("its logs are kept in ", 1)[1])
    try:
        assert "InjectedFault" in (kept / "agent-2.log").read_text()
        assert (kept / "orchestrator.log").exists()
    finally:
        shutil.rmtree(kept)
def test_the_router_in_a_process_of_its_own_records_and_is_measured(ring5: Path, tmp_path: Path) -> None:
    """The lever of the router's runtimes: `cosim router --record` as a child with ZENOH_RUNTIME."""
    from orchestrator.bus.session import CLIENT_RUNTIME

    result = lockstep(ring5, STEPS, tmp_path, router_env={"ZENOH_RUNTIME": CLIENT_RUNTIME})
    assert result["steps"] == STEPS
    assert "router" in result["cpu_us_per_step"] and "launcher" not in result["cpu_us_per_step"]
    traces = list(tmp_path.glob("*/trace.mcap"))
    assert len(traces) == 1 and traces[0].stat().st_size > 0


def test_a_run_with_lowlatency_on_every_session_completes(ring5: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from orchestrator.bus.session import LOWLATENCY_ENV

    monkeypatch.setenv(LOWLATENCY_ENV, "1")  # the router in this process and every child alike
    assert lockstep(ring5, STEPS, tmp_path)["steps"] == STEPS


@pytest.mark.parametrize("options", [{}, {"attachment": True, "recorder": "count"},
                                     {"codec": False, "recorder": None}],
                         ids=["minimal", "attachment", "no-codec-no-recorder"])
def test_the_minimal_pattern_steps_and_its_recorder_takes_every_message(
        ring5: Path, tmp_path: Path, options: dict) -> None:
    from orchestrator.bench.minimal import minimal_lockstep

    result = minimal_lockstep(ring5, STEPS, tmp_path, **options)
    assert result["steps"] == STEPS and result["steps_per_s"] > 0
    # clock, 5 plant states, the truth bundle, the leader's state, each agent's state and control
    assert result["recorded"] == (None if options.get("recorder", "decode") is None else 18 * STEPS)
    assert set(result["cpu_us_per_step"]) == {"launcher", "orchestrator", "leader", "total",
                                              *(f"agent-{i}" for i in range(1, 6))}


@pytest.mark.parametrize("recorder", ["router", "process"])
def test_the_router_in_the_orchestrators_process_records_the_run(ring5: Path, tmp_path: Path,
                                                                  recorder: str) -> None:
    """The lever of the hop: the orchestrator hosts the router, the recorder on its session or a
    client; the recording is complete either way."""
    import json

    result = lockstep(ring5, STEPS, tmp_path, recorder, router_in_orchestrator=True)
    assert result["steps"] == STEPS and "launcher" not in result["cpu_us_per_step"]
    checks = [json.loads(p.read_text()) for p in tmp_path.glob("*/recording.json")]
    assert len(checks) == 1 and checks[0]["complete"] is True, checks
