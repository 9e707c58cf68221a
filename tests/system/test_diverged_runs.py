"""A run that blows up ends with a verdict: `cosim reference`, `cosim run` and `cosim sweep` (both
modes) stop at the same step with the same line and exit code 5; the trace up to it is kept,
valid and says so; inspect, plot and plot-sweep read it without a traceback.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq

from orchestrator.errors import EXIT_DIVERGED
from orchestrator.trace.reader import TraceContents, iter_records, read_metadata
from tests.helpers.cosim import cosim, plant_states, summary, write_scenario
from tests.system.test_trace_validity import empty_summary_offsets

# The settings of a scenario that diverges: `default` sampled at 10 ms (it leaves the velocity
# bound at step 7). Every test here takes them from this one place, so that a later check that
# refuses such scenarios before they run can be told to let them run by adding its --set here.
DIVERGING = ["--set", "simulation.step=0.01", "--set", "simulation.sampling_check=off"]
DIVERGED_STEP = 7


def _assert_valid(trace: Path) -> None:
    """Every message fits its channel's JSON schema, and pymcap-cli's doctor (a validator this
    project did not write; tests/system/test_trace_validity.py) finds the file whole."""
    contents = TraceContents()
    for _topic, record in iter_records(trace, contents):
        schema = contents.schemas[contents.channels[record.channel_id].schema_id]
        jsonschema.validate(json.loads(record.data), json.loads(schema.data))
    assert not contents.truncated and not contents.damaged
    doctor = Path(sys.executable).parent / "pymcap-cli"
    if doctor.exists():
        done = subprocess.run([str(doctor), "doctor", "--format", "jsonl", str(trace)],
                              capture_output=True, text=True)
        lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
        assert any(f.get("type") == "summary" and f.get("complete") for f in lines), done.stdout
        errors = {f["code"] for f in lines if f.get("type") == "finding" and f.get("severity") == "error"}
        # the known false positive of docs/TRACES.md, only where the group really is empty
        if "SUMMARY_OFFSET_WITHOUT_GROUP" in errors:
            assert empty_summary_offsets(trace) == [10]
        assert errors <= {"SUMMARY_OFFSET_WITHOUT_GROUP"}, done.stdout


def _verdict(stderr: str, command: str) -> str:
    last = stderr.strip().splitlines()[-1]
    prefix = f"cosim {command}: "
    assert last.startswith(prefix + "diverged at step "), stderr
    return last[len(prefix):]


def test_reference_and_run_stop_at_the_same_step_with_the_same_line(tmp_path: Path, fmus: Path) -> None:
    ref = cosim("reference", "default", *DIVERGING, "--duration", "5", "--out", str(tmp_path / "ref"),
                check=False)
    run = cosim("run", "default", *DIVERGING, "--duration", "5", "--out", str(tmp_path / "run"),
                check=False)
    assert ref.returncode == run.returncode == EXIT_DIVERGED, (ref.stderr, run.stderr)
    line = _verdict(ref.stderr, "reference")
    assert line == _verdict(run.stderr, "run")
    assert line.startswith(f"diverged at step {DIVERGED_STEP} (t = 0.07 s): |qd_")
    assert "is beyond simulation.divergence_velocity_bound = 10000 rad/s" in line
    for out in (tmp_path / "ref", tmp_path / "run"):
        said = summary(out)
        assert said["outcome"] == said["error"] == line
        assert said["diverged"]["step"] == DIVERGED_STEP
        assert said["completion"]["state"] == "diverged" and said["steady_state"] is False
        trace = out / "trace.mcap"
        end = read_metadata(trace)["end"]  # through the summary section: the file was finished
        assert end["ok"] is False and end["outcome"] == line and end["diverged"]["step"] == DIVERGED_STEP
        # steps 0..k-1 whole, nothing of step k: the check comes before anything of it is said
        steps = {step for (_node, step) in plant_states(trace)}
        assert steps == set(range(DIVERGED_STEP))
        _assert_valid(trace)
        report = cosim("inspect", str(trace)).stdout
        assert f"sync metrics (recomputed; diverged, not a steady state ({line})" in report
        assert "steady state," not in report
    assert cosim("diff", str(tmp_path / "ref" / "trace.mcap"),
                 str(tmp_path / "run" / "trace.mcap")).returncode == 0  # identical, bit for bit
    assert summary(tmp_path / "run")["recording"]["complete"] is True


def test_sweep_points_diverge_where_the_runs_do_in_both_modes(tmp_path: Path, fmus: Path) -> None:
    sweep = ["sweep", "default", "--vary", "simulation.step=0.001,0.01", "--duration", "0.3",
             "--set", "simulation.sampling_check=off", "--jobs", "1"]
    done = cosim(*sweep, "--out", str(tmp_path / "ref"))
    cosim(*sweep, "--mode", "distributed", "--out", str(tmp_path / "dist"), timeout=600)
    ref, dist = pq.read_table(tmp_path / "ref" / "results.parquet"), pq.read_table(
        tmp_path / "dist" / "results.parquet")
    assert ref.equals(dist)
    rows = ref.to_pylist()
    assert rows[0]["outcome"] == "ok" and rows[0]["diverged_step"] is None
    assert rows[1]["diverged_step"] == DIVERGED_STEP
    assert "1 diverged, 1 ok" in done.stdout
    # the same line as `cosim reference` of that point, and as its summary.json
    alone = cosim("reference", "default", *DIVERGING, "--duration", "0.3", "--out",
                  str(tmp_path / "alone"), check=False)
    assert alone.returncode == EXIT_DIVERGED
    assert rows[1]["outcome"] == _verdict(alone.stderr, "reference") == summary(tmp_path / "alone")["outcome"]
    journal = [json.loads(line) for line in (tmp_path / "ref" / "points.jsonl").read_text().splitlines()]
    assert journal[1]["metrics"]["completion"]["state"] == "diverged"
    # plot-sweep counts it as diverged and draws it
    table = cosim("plot-sweep", str(tmp_path / "ref"), "--summary").stdout.splitlines()
    assert table[2].startswith("| 0.001 | 1 | 0 |") and table[3].startswith("| 0.01 | 1 | 1 |")
    # no point left to summarise: said, not a nan (the transient column: 0 of 0 points)
    assert table[3].endswith("| - | - | - | 0/0 |"), table[3]
    drawn = cosim("plot-sweep", str(tmp_path / "ref"))
    assert Path(drawn.stdout.strip()).stat().st_size > 10_000
    assert "Traceback" not in drawn.stderr and "Warning" not in drawn.stderr


BLOWING_PLANT = """
name = "blowing"
[simulation]
step = 0.001
duration = 0.05
sampling_check = "off"  # the check's own linearisation would meet the non-finite output first
[graph]
followers = 2
edges = [[1, 2], [2, 1]]
pinned = { 1 = 1.0 }
[plants.default]
fmu = "FMU"
map = { torque = "u", position = "y[1]", velocity = "y[2]" }
# x' = 1e308 x: the first period takes the state past the largest double
parameters = { A = [[0.0, 1.0], [1e308, 0.0]], B = [0.0, 1.0], x0 = [0.1, 0.0] }
"""


def test_a_plant_output_not_finite_is_divergence_in_both_modes(tmp_path: Path, fmus: Path) -> None:
    scenario = write_scenario(tmp_path / "blowing.toml", BLOWING_PLANT.replace(
        "FMU", str(fmus / "pythonfmu3" / "PyStateSpace.fmu")))
    lines = []
    for command in ("reference", "run"):
        done = cosim(command, str(scenario), "--out", str(tmp_path / command), check=False)
        assert done.returncode == EXIT_DIVERGED, done.stderr
        lines.append(_verdict(done.stderr, command))
        # step 0 whole: the output of its period is x_1(t_1), so the run diverged at step 1
        assert {step for (_node, step) in plant_states(tmp_path / command / "trace.mcap")} == {0}
        assert summary(tmp_path / command)["outcome"] == lines[-1]
    assert lines[0] == lines[1]
    assert lines[0].startswith("diverged at step 1 (t = 0.001 s): follower 1's plant output is not "
                               "finite under u = ")
    assert "output 'y[1]' (role position) is nan" in lines[0]
