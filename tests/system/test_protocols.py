"""Controllers as plug-ins (docs/PROTOCOL.md §7), end to end through the command line.

Every built-in protocol and a user's own class, from the scenario's folder: a
distributed run equals `cosim reference` bit for bit (over lossy, delayed links,
so the ages a controller sees matter); bad protocols are refused before
anything starts; a controller that returns NaN is named with its step.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_DIVERGED
from orchestrator.trace.reader import TraceContents, iter_messages
from tests.helpers.cosim import REPO, cosim, plant_states, summary

# delayed, jittered and lossy links: every held value has an age, and ages vary
LOSSY = ["--set", "links.default.p=0.2", "--set", "links.default.delay=3", "--set", "links.default.jitter=2"]

USER_CONTROLLER = '''
class Spring:
    """u = k e1 + d e2 on the held values, k and d from [control.options]."""

    def __init__(self, setup):
        self.k = setup.control["options"]["k"]
        self.d = setup.control["options"]["d"]
        self.b = setup.pinning_gain

    def step(self, obs):
        e1 = sum(n.weight * (n.state[0] - obs.own[0]) for n in obs.neighbours)
        e2 = sum(n.weight * (n.state[1] - obs.own[1]) for n in obs.neighbours)
        if obs.leader is not None:
            e1 += self.b * (obs.leader.state[0] - obs.own[0])
            e2 += self.b * (obs.leader.state[1] - obs.own[1])
        return {"u": self.k * e1 + self.d * e2, "e1": e1, "oldest": max(
            [n.age for n in obs.neighbours], default=0)}
'''

NAN_CONTROLLER = '''
class Breaks:
    def __init__(self, setup):
        self.node = setup.node

    def step(self, obs):
        return {"u": float("nan") if obs.step >= 7 and self.node == 2 else 0.0}
'''


def user_scenario(folder: Path, module: str, text: str, cls: str, extra: str = "") -> Path:
    """A scenario file next to the module of its controller: control.protocol names it."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{module}.py").write_text(text)
    scenario = folder / "user.toml"
    scenario.write_text(f'name = "user"\n[control]\nprotocol = "{module}:{cls}"\n{extra}')
    return scenario


def controls(trace: Path) -> dict[tuple[int, int], dict]:
    """(agent, step) -> the agent control message, every one in the trace."""
    return {(int(topic.split("/")[3]), message["step"]): message
            for topic, message in iter_messages(trace, TraceContents())
            if topic.endswith("/control") and "/agent/" in topic}


def assert_run_equals_reference(tmp_path: Path, scenario: str, *extra: str) -> dict:
    args = [scenario, "--duration", "0.5", "--seed", "4", *LOSSY, *extra]
    cosim("reference", *args, "--out", str(tmp_path / "ref"))
    cosim("run", *args, "--out", str(tmp_path / "run"))
    reference, distributed = (tmp_path / "ref" / "trace.mcap"), (tmp_path / "run" / "trace.mcap")
    assert len(plant_states(reference)) == 5 * 500
    assert plant_states(distributed) == plant_states(reference)  # exact floats
    reference_controls = controls(reference)
    assert controls(distributed) == reference_controls  # every signal, every age, to the bit
    assert summary(tmp_path / "run")["links"] == summary(tmp_path / "ref")["links"]
    return reference_controls


@pytest.mark.parametrize("protocol", ["das-lewis", "das-lewis-age", "ren-beard"])
def test_each_built_in_protocol_runs_distributed_equal_to_its_reference(
        tmp_path: Path, fmus: Path, protocol: str) -> None:
    messages = assert_run_equals_reference(tmp_path, "default", "--set", f"control.protocol={protocol}")
    signals = set().union(*(m.keys() for m in messages.values()))
    nn_signals = {"step", "t", "u", "e1", "e2", "r", "f_hat", "W", "links"}
    expected = {"das-lewis": nn_signals, "das-lewis-age": nn_signals | {"adapting"},
                "ren-beard": {"step", "t", "u", "e1", "e2", "links"}}  # no NN: no f_hat, no W
    assert signals == expected[protocol]


def test_a_users_controller_from_the_scenario_folder_runs_distributed_equal_to_reference(
        tmp_path: Path, fmus: Path) -> None:
    scenario = user_scenario(tmp_path / "mine", "spring", USER_CONTROLLER, "Spring",
                             "[control.options]\nk = 400.0\nd = 40.0\n")
    messages = assert_run_equals_reference(tmp_path, str(scenario))
    oldest = [m["oldest"] for m in messages.values()]
    assert max(oldest) >= 3  # the delay of 3 steps reached the controller as ages
    report = cosim("inspect", str(tmp_path / "ref" / "trace.mcap")).stdout
    assert "rms(f-f_hat) -" in report  # no f_hat: the NN error is reported absent, not made up


def test_a_sweep_varies_the_protocol(tmp_path: Path, fmus: Path) -> None:
    import pyarrow.parquet as pq

    scenario = user_scenario(tmp_path / "mine", "spring", USER_CONTROLLER, "Spring",
                             "[control.options]\nk = 400.0\nd = 40.0\n")
    out = tmp_path / "sweep"
    cosim("sweep", str(scenario), "--vary", "control.protocol=das-lewis,spring:Spring",
          "--duration", "0.3", "--jobs", "1", "--out", str(out))
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted(r["control.protocol"] for r in rows) == ["das-lewis", "spring:Spring"]
    by_protocol = {r["control.protocol"]: r for r in rows}
    # each point is its protocol's reference run: the sweep's row is what `cosim reference` gives
    for protocol, row in by_protocol.items():
        cosim("reference", str(scenario), "--set", f"control.protocol={protocol}", "--duration", "0.3",
              "--out", str(tmp_path / protocol.replace(":", "_")))
        expected = summary(tmp_path / protocol.replace(":", "_"))["last_5s"]["max_abs_q_error"]
        assert row["disagreement"] == expected
    assert by_protocol["spring:Spring"]["disagreement"] != by_protocol["das-lewis"]["disagreement"]


def refused(*args: str, out: Path) -> str:
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", *args, "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert not out.exists() or not any(out.iterdir())  # nothing started, nothing written
    return lines[0]


@pytest.mark.parametrize("command", ["run", "reference", "sweep"])
def test_bad_protocols_are_refused_in_one_line_before_anything_starts(
        tmp_path: Path, fmus: Path, command: str) -> None:
    extra = ["--vary", "links.default.p=0,0.1"] if command == "sweep" else []
    unknown = refused(command, "default", "--set", "control.protocol=das-lewiss", *extra,
                      out=tmp_path / "a")
    assert "control.protocol" in unknown and "das-lewiss" in unknown and "built-in" in unknown
    broken = user_scenario(tmp_path / "broken", "broken", "import no_such_module_here\n", "X")
    line = refused(command, str(broken), *extra, out=tmp_path / "b")
    assert "does not import" in line and "no_such_module_here" in line
    no_step = "class X:\n    def __init__(self, setup): pass\n"
    missing = user_scenario(tmp_path / "missing", "nostep", no_step, "X")
    line = refused(command, str(missing), *extra, out=tmp_path / "c")
    assert "no method step(observation)" in line
    absent = user_scenario(tmp_path / "absent", "empty", "", "Nothing")
    assert "has no Nothing" in refused(command, str(absent), *extra, out=tmp_path / "d")


def test_a_controller_returning_nan_is_named_with_its_step(tmp_path: Path, fmus: Path) -> None:
    scenario = user_scenario(tmp_path / "nan", "breaks", NAN_CONTROLLER, "Breaks")
    reference = cosim("reference", str(scenario), "--duration", "0.1", "--out", str(tmp_path / "ref"),
                      check=False)
    assert reference.returncode == EXIT_DIVERGED  # a control that is not finite: the run diverged
    assert "agent 2" in reference.stderr and "step 7" in reference.stderr and "nan" in reference.stderr
    run = cosim("run", str(scenario), "--duration", "0.1", "--out", str(tmp_path / "run"), check=False)
    assert run.returncode == EXIT_DIVERGED
    last = run.stderr.strip().splitlines()[-1]
    assert "agent 2" in last and "step 7" in last and "breaks:Breaks" in last


def test_a_trace_without_a_network_still_plots_and_inspects(tmp_path: Path, fmus: Path) -> None:
    cosim("reference", "default", "--duration", "0.5", "--set", "control.protocol=ren-beard",
          "--out", str(tmp_path / "ref"))
    trace = tmp_path / "ref" / "trace.mcap"
    cosim("plot", str(trace), "--out", str(tmp_path / "figures"))
    assert sorted(p.name for p in (tmp_path / "figures").glob("*.png")) == [
        "fig2_states.png", "fig3_errors.png", "fig4_f_vs_fhat.png", "fig5_weights.png", "fig6_phase.png"]
    result = summary(tmp_path / "ref")
    assert result["last_5s"]["rms_f_error"] is None and result["last_5s"]["max_abs_W"] == 0.0
    assert result["last_5s"]["max_abs_u"] > 0.0
