"""Lines that misled (issue 31, items 8-17; issue 34.9): each now says what is true."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_DIVERGED
from tests.helpers.cosim import cosim, summary

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[2]

PD = '''
class PD:
    def __init__(self, setup):
        self.k = setup.control["options"]["k"]

    def step(self, obs):
        return {"u": -self.k * obs.own[0]}
'''


@pytest.fixture(scope="module")
def ren_beard(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> tuple[Path, str]:
    """A protocol without an NN (no f_hat, no W), on plants that have a truth output."""
    out = tmp_path_factory.mktemp("lines") / "rb"
    done = cosim("reference", "default", "--duration", "0.5", "--set", "control.protocol=ren-beard",
                 "--out", str(out))
    return out, done.stdout


def test_no_estimate_is_said_as_such_not_as_missing_truth(ren_beard: tuple[Path, str]) -> None:
    """31.8: "rms(f-f_hat) = n/a (no truth output)" though every plant has a truth output."""
    out, stdout = ren_beard
    assert "rms(f-f_hat) = n/a (no NN estimate from this protocol)" in stdout
    result = summary(out)
    assert result["followers_without_truth"] == [] and result["followers_without_f_hat"] == [1, 2, 3, 4, 5]


def test_the_figures_say_why_the_nn_panels_are_empty(ren_beard: tuple[Path, str], tmp_path: Path) -> None:
    """31.8: `cosim plot` "left out ... 2500 values that are not finite" (the absent f_hat), and
    Figs 3-5 had empty panels without a word."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.trace.figures import Figures, fig3_errors, fig4_f_vs_fhat, fig5_weights
    from orchestrator.trace.series import read_trace

    trace = ren_beard[0] / "trace.mcap"
    data = read_trace(trace)
    assert data.clipped is None
    figures = Figures(data, sorted(data.plant), dict.fromkeys(data.plant, "k"), plt)
    for draw, note in ((fig3_errors, "no NN estimate from this protocol"),
                       (fig4_f_vs_fhat, "node 1: no NN estimate from this protocol"),
                       (fig5_weights, "node 1: no NN weights from this protocol")):
        fig = draw(figures)
        texts = [text.get_text() for ax in fig.axes for text in ax.texts]
        plt.close(fig)
        assert note in texts, (draw.__name__, texts)
    done = cosim("plot", str(trace), "--out", str(tmp_path / "figs"))
    assert "not finite" not in done.stdout


def test_the_window_length_is_the_span_it_covers(ren_beard: tuple[Path, str]) -> None:
    """31.12: window.length_s was the setting (5.0) for a window [0, 0.5]."""
    window = summary(ren_beard[0])["window"]
    assert (window["from_s"], window["to_s"], window["length_s"], window["setting_s"]) == (0.0, 0.5, 0.5, 5.0)


def test_run_folders_are_diffed_by_their_traces(ren_beard: tuple[Path, str]) -> None:
    """31.15: `cosim diff runs/a runs/b` said "is a folder"."""
    done = cosim("diff", str(ren_beard[0]), str(ren_beard[0]), check=False)
    assert done.returncode == 0, done.stderr


def test_the_layout_does_not_call_the_local_disagreements_fig_3(ren_beard: tuple[Path, str]) -> None:
    """31.16: the layout's "Fig 3" plotted e1/e2, `cosim plot`'s Fig 3 q_i - q_0."""
    from orchestrator.trace.layout import make_layout

    for panel in make_layout(ren_beard[0] / "trace.mcap")["configById"].values():
        paths = [p["value"] for p in panel.get("paths", [])]
        if any(p.endswith(".e1") or p.endswith(".e2") for p in paths):
            assert not panel["title"].startswith("Fig 3"), panel["title"]
            assert "e1_i, e2_i" in panel["title"]


def test_a_law_without_lambda_and_c_is_not_described_with_them(tmp_path: Path, fmus: Path) -> None:
    """31.11: validate printed "lambda = 10, c = 100" for a PD plug-in, and inspect the
    description it inherited through `extends` ("... NN on")."""
    (tmp_path / "pd.py").write_text(PD)
    scenario = tmp_path / "pd.toml"
    scenario.write_text('extends = "default"\nname = "pd"\n[control]\nprotocol = "pd:PD"\n'
                        "options = { k = 5.0 }\n")
    done = cosim("validate", str(scenario))
    assert "lambda =" not in done.stdout.splitlines()[0] and ", control.protocol = pd:PD)" in done.stdout
    cosim("reference", str(scenario), "--duration", "0.01", "--out", str(tmp_path / "run"))
    report = cosim("inspect", str(tmp_path / "run")).stdout
    assert "NN on" not in report and "scenario pd: " in report.splitlines()


def test_a_distributed_runs_lines(tmp_path: Path, fmus: Path) -> None:
    """31.14: the end event of a run without --realtime said policy "abort" (the agent-loss
    policy, under a name the real-time one also has); 31.17: "wall 8.32 s" held the start-up
    unsaid, and "1 steps"."""
    out = tmp_path / "run"
    done = cosim("run", "default", "--duration", "0.001", "--out", str(out))
    first = done.stdout.splitlines()[0]
    assert re.fullmatch(r"1 step, simulated 0\.001 s, wall \S+ s \(steps \S+ s, start-up and "
                        r"shutdown \S+ s\)", first), first
    assert summary(out)["stepping_s"] < summary(out)["wall_time_s"]
    cosim("export", str(out), "--out", str(tmp_path / "csv"))
    with open(tmp_path / "csv" / "events.csv") as stream:
        end = [row for row in csv.DictReader(stream) if row["kind"] == "end"]
    assert len(end) == 1 and "policy" not in end[0] and end[0]["on_agent_loss"] == "abort"


def test_a_period_the_leaders_integrator_cannot_take_is_refused_naming_the_leader(
        tmp_path: Path, fmus: Path) -> None:
    """34.9: at h >= 0.3 s the leader's RK4 blew up, and the verdict blamed a follower."""
    at_300ms = ("default", "--set", "simulation.step=0.3", "--duration", "3",
                "--set", "simulation.sampling_check=off")
    for done in (cosim("validate", *at_300ms, check=False),
                 cosim("reference", *at_300ms, "--out", str(tmp_path / "ref"), check=False)):
        assert done.returncode == 2, (done.returncode, done.stderr)
        line = done.stderr.strip()
        assert "\n" not in line and "the leader's own integrator" in line
        assert "stable up to h = 0.278 s" in line
    assert cosim("validate", "default", "--set", "simulation.step=0.25", "--duration", "3",
                 "--set", "simulation.sampling_check=off").returncode == 0


def test_layout_of_a_damaged_graph_record_is_one_line(tmp_path: Path) -> None:
    """34.9: a KeyError from `cosim layout`."""
    from tests.system.test_damaged_traces import lookalike

    trace = lookalike(tmp_path / "look.mcap", {}, {"run": json.dumps({"run_id": "look"}),
                                               "graph": json.dumps({"nodes": 2})})
    done = cosim("layout", str(trace), "--out", str(tmp_path / "l.json"), check=False)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "no follower count" in done.stderr


def test_the_docs_give_a_nan_torque_its_exit_code() -> None:
    """34.9: docs/PROTOCOL.md said a NaN torque exits 1; it exits 5 (tests/system/test_protocols.py
    runs one)."""
    text = " ".join((REPO / "docs" / "PROTOCOL.md").read_text().split())
    assert f"(`NumericalFault`, exit code {EXIT_DIVERGED}, a divergence" in text
    assert "exit code 1); the traceback" in text  # a torque that is not a number: 1


def test_a_sweep_of_runs_shorter_than_the_window_flags_its_table_and_heat_map(
        tmp_path: Path, fmus: Path) -> None:
    """31.13: every cell of a sweep of short runs showed 0.8 (the initial offset) "over the last
    window", with only a warning on stderr to say otherwise."""
    from orchestrator.sweep.plot import _cells, _metric_label
    from orchestrator.sweep.table import read_table

    out = tmp_path / "sweep"
    cosim("sweep", "default", "--vary", "control.c=100,200", "--vary", "control.lambda=10",
          "--duration", "0.2", "--jobs", "1", "--out", str(out))
    table = cosim("plot-sweep", str(out), "--summary").stdout.splitlines()
    assert table[0].endswith("| transient |") and all(row.endswith("| 1/1 |") for row in table[2:4])
    assert "transient: the runs are no longer than their metrics window" in table[-1]
    cells = _cells(read_table(out), [["control.c"], ["control.lambda"]], "disagreement")
    assert _metric_label("disagreement", cells) == \
        "max_i |q_i - q_0| over the window (transient: whole run) [rad]"
    cosim("plot-sweep", str(out))  # the heat map, its cells marked "transient"
