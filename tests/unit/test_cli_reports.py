"""What the command line prints about a run is true: windows, selections, flags, --help.

Each test runs `cosim reference` briefly (well under a second of simulated time) or
`orchestrator.cli.main` in-process; longer and multi-process checks are in
tests/system/.
"""

from __future__ import annotations

import argparse
import json
from importlib.metadata import version
from pathlib import Path

import pytest
from mcap.reader import make_reader

from orchestrator.cli import main
from orchestrator.cli.main import build_parser
from orchestrator.cli.report import print_summary
from orchestrator.trace.metrics import trace_metrics


def _reference(out: Path, *extra: str) -> Path:
    assert main(["reference", "default", "--duration", "0.5", "--out", str(out), "--force",
                 *extra]) == 0
    return out / "trace.mcap"


@pytest.fixture(scope="module")
def short_trace(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    """0.5 s of `default`: much shorter than the default 5 s metrics window."""
    return _reference(tmp_path_factory.mktemp("short"))


def _summary(trace: Path) -> dict:
    return json.loads((trace.parent / "summary.json").read_text())


def _payloads(trace: Path) -> list[tuple[str, bytes]]:
    with open(trace, "rb") as stream:
        return [(channel.topic, message.data)
                for _schema, channel, message in make_reader(stream).iter_messages()]


# item 2: the metrics window

def test_short_run_is_not_called_a_steady_state(tmp_path: Path, fmus: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    trace = _reference(tmp_path / "run")
    out = capsys.readouterr().out
    assert "last 5 s" not in out
    assert ("whole run t in [0, 0.5] s (shorter than the 5 s window: transient, not steady state): "
            "max|q_i-q_0| = 8.000e-01 rad") in out  # the initial offset, said to be one
    summary = _summary(trace)
    assert summary["window"] == {"from_s": 0.0, "to_s": 0.5, "steps": 500, "length_s": 0.5,
                                 "setting_s": 5.0}
    assert summary["steady_state"] is False
    assert summary["last_5s"]["max_abs_q_error"] == pytest.approx(0.8)  # key kept for its readers


def test_metrics_window_flag(tmp_path: Path, fmus: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trace = _reference(tmp_path / "run", "--metrics-window", "0.2")
    assert "steady state, t in [0.3, 0.5] s: max|q_i-q_0| = " in capsys.readouterr().out
    summary = _summary(trace)
    assert summary["window"]["length_s"] == pytest.approx(0.2)
    assert {k: summary["window"][k] for k in ("from_s", "to_s", "steps", "setting_s")} == \
        {"from_s": 0.3, "to_s": 0.5, "steps": 200, "setting_s": 0.2}
    assert summary["steady_state"] is True
    # the trace records the window, so inspect recomputes the same numbers
    assert main(["inspect", str(trace), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["metadata"]["scenario"]["simulation"]["metrics_window"] == 0.2
    for key in ("window", "window_s", "steady_state", "last_5s", "steps"):
        assert report["metrics"][key] == summary[key], key
    assert main(["inspect", str(trace)]) == 0
    assert "sync metrics (recomputed; steady state, t in [0.3, 0.5] s, 200 steps):" in \
        capsys.readouterr().out


def test_window_of_an_older_trace_is_5_s(short_trace: Path) -> None:
    from orchestrator.trace.metrics import WINDOW_S, metrics_window_of

    assert metrics_window_of({}) == WINDOW_S == 5.0
    assert metrics_window_of({"scenario": {"simulation": {"step": 0.001}}}) == 5.0
    assert metrics_window_of({"scenario": {"simulation": {"metrics_window": 2}}}) == 2.0
    assert metrics_window_of({"scenario": {"simulation": {"metrics_window": "x"}}}) == 5.0
    explicit, _ = trace_metrics(short_trace, window_s=0.1)
    assert explicit["window"]["from_s"] == pytest.approx(0.4) and explicit["steady_state"]


def test_missing_truth_is_not_printed_as_a_perfect_estimate(capsys: pytest.CaptureFixture[str]) -> None:
    metrics = {"max_abs_q_error": 1e-3, "rms_q_error": 1e-3, "max_abs_qd_error": 1e-3,
               "rms_qd_error": 1e-3, "rms_f_error": None, "max_abs_W": 1.0, "max_abs_u": 2.0}
    print_summary({"steps": 20000, "simulated_time_s": 20.0, "wall_time_s": 1.0, "last_5s": metrics,
                   "window": {"from_s": 15.0, "to_s": 20.0, "steps": 5000, "length_s": 5.0},
                   "steady_state": True})
    out = capsys.readouterr().out
    assert "steady state, t in [15, 20] s: " in out
    assert "rms(f-f_hat) = n/a (no truth output)" in out


def test_figures_label_their_window_truly(short_trace: Path) -> None:
    from orchestrator.trace.figures import Figures
    from orchestrator.trace.series import read_trace

    figures = Figures(read_trace(short_trace), [1], {1: "red"}, plt=None)
    assert figures.steady_label == "whole run: shorter than the 5 s window, transient included"
    assert figures.steady_from == 0.0


# item 3: inspect --from/--to

def test_inspect_window_is_the_selections(short_trace: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(short_trace), "--json", "--from", "0.2", "--to", "0.3"]) == 0
    metrics = json.loads(capsys.readouterr().out)["metrics"]
    assert metrics["steps"] == 101  # steps 200..300
    assert metrics["window_s"] == pytest.approx([0.2, 0.301])
    assert metrics["window"]["steps"] == 101
    assert main(["inspect", str(short_trace), "--from", "0.2", "--to", "0.3"]) == 0
    text = capsys.readouterr().out
    assert "selection: topic *, t in [0.2, 0.3] s" in text
    assert "whole selection t in [0.2, 0.301] s (shorter than the 5 s window), 101 steps" in text
    assert "(whole selection: max|W|" in text  # not "whole run": it is the selection's


@pytest.mark.parametrize(("selection", "message"), [
    (["--from", "0.4", "--to", "0.2"], "--from 0.4 --to 0.2: the selection is empty (--from is after --to)"),
    (["--from", "50"], "--from 50: no step of the trace is in the selection (its steps are at t in "
                       "[0, 0.499] s)"),
    (["--to", "-1"], "--to -1: no step of the trace is in the selection"),
    (["--from", "0.2004", "--to", "0.2006"], "--from 0.2004 --to 0.2006: no step of the trace"),
    (["--from", "nan"], "argument --from: 'nan' is not a finite number of seconds"),
])
def test_inspect_empty_selection_refused(short_trace: Path, capsys: pytest.CaptureFixture[str],
                                         selection: list[str], message: str) -> None:
    try:
        code = main(["inspect", str(short_trace), *selection])
    except SystemExit as done:  # argparse's own refusal
        code = done.code
    assert code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], captured.err


# item 6: cosim reference --loss

def test_reference_loss_composes_and_equals_setting_p(tmp_path: Path, fmus: Path) -> None:
    flag = _reference(tmp_path / "flag", "--loss", "0.3", "--set", "links.default.delay=1")
    by_hand = _reference(tmp_path / "set", "--set", "links.default.p=0.3", "--set", "links.default.delay=1")
    assert _payloads(flag) == _payloads(by_hand)
    links = _summary(flag)["links"]
    assert all(edge["dropped"] > 0 for edge in links.values())
    assert all(edge["mean_age_steps"] > 1.0 for edge in links.values())  # the delay stayed


# item 7: --version, --help text, plot next to the trace, one-line argparse errors

def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"cosim {version('cosim')}"


# router --listen is defined in orchestrator/cli/processes.py, under another change as this was
# written; take it out of here once it has its help text
KNOWN_GAPS: set[str] = set()


def test_every_option_has_help() -> None:
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = {f"cosim {a.dest}" for a in parser._actions if not a.help}
    for name, sub in commands.choices.items():
        for action in sub._actions:
            if not action.help:
                missing.add(f"{name} {action.option_strings[-1] if action.option_strings else action.dest}")
    assert missing <= KNOWN_GAPS, sorted(missing - KNOWN_GAPS)
    assert "--metrics-window" in commands.choices["reference"].format_help()
    assert "--loss" in commands.choices["reference"].format_help()


def test_plot_without_out_writes_next_to_the_trace(tmp_path: Path, short_trace: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    trace = tmp_path / "run" / "trace.mcap"
    trace.parent.mkdir()
    shutil.copy(short_trace, trace)
    assert main(["plot", str(trace)]) == 0
    printed = [Path(line) for line in capsys.readouterr().out.split()]
    assert len(printed) == 5
    assert all(p.parent == tmp_path / "run" / "figures" and p.is_file() for p in printed)


def test_bad_option_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["validate", "--duration", "abc"])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["cosim validate: argument --duration: invalid float value: 'abc' "
                   "(see cosim validate --help)"]
