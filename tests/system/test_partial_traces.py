"""Every tool reads a diverged or partial trace without a traceback, and says what it is: `cosim
plot` draws what is finite and says what it clipped; `cosim inspect` says "diverged" or
"incomplete: N of M steps", never "steady state". A plant without a truth output is named.
"""

from __future__ import annotations

import json
from pathlib import Path

from tests.helpers.cosim import cosim, summary, truncate, write_scenario
from tests.system.test_diverged_runs import DIVERGING
from tests.system.test_swap_in import SWAPPED

# the diverging scenario with the bounds out of the way: it runs on to 1e254 rad, as every
# run did before divergence was a verdict (a trace such runs left behind)
UNBOUNDED = [*DIVERGING, "--set", "simulation.divergence_bound=1e300",
             "--set", "simulation.divergence_velocity_bound=1e300"]


def _plotted(trace: Path, out: Path) -> str:
    done = cosim("plot", str(trace), "--out", str(out), check=False)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "Warning" not in done.stderr, done.stderr
    for name in ("fig2_states", "fig3_errors", "fig4_f_vs_fhat", "fig5_weights", "fig6_phase"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    return done.stdout


def test_plot_draws_what_is_finite_of_a_run_gone_to_1e254(tmp_path: Path, fmus: Path) -> None:
    cosim("reference", "default", *UNBOUNDED, "--duration", "5", "--out", str(tmp_path / "run"))
    assert summary(tmp_path / "run")["last_5s"]["max_abs_q_error"] > 1e200  # what it ran to
    said = _plotted(tmp_path / "run" / "trace.mcap", tmp_path / "figures")
    notes = [line for line in said.splitlines() if line.startswith("note: left out of the figures ")]
    assert len(notes) == 1, said
    assert "values that are not finite or beyond ±1e+150 (from step " in notes[0]


def test_plot_and_inspect_read_a_diverged_run(tmp_path: Path, fmus: Path) -> None:
    cosim("reference", "default", *DIVERGING, "--out", str(tmp_path / "run"), check=False)
    trace = tmp_path / "run" / "trace.mcap"
    said = _plotted(trace, tmp_path / "figures")
    assert "left out" not in said  # stopped at the bound: every value recorded is drawable
    report = json.loads(cosim("inspect", "--json", str(trace)).stdout)
    assert report["metrics"]["completion"]["state"] == "diverged"
    assert report["metrics"]["steady_state"] is False


def test_inspect_calls_a_half_trace_incomplete_never_steady_state(tmp_path: Path, fmus: Path) -> None:
    # 0.6 s: longer than a 0.4 s window (the trace records it), so the whole trace is a steady state
    cosim("reference", "default", "--duration", "0.6", "--metrics-window", "0.4",
          "--out", str(tmp_path / "run"))
    whole = tmp_path / "run" / "trace.mcap"
    assert "sync metrics (recomputed; steady state, t in [0.2, 0.6] s" in cosim("inspect", str(whole)).stdout
    cut = truncate(whole, tmp_path / "cut.mcap", 0.7)
    mended = tmp_path / "mended.mcap"
    cosim("repair", str(cut), "--out", str(mended))
    for trace, why in ((cut, "the trace is cut short"), (mended, "the trace has no end")):
        done = cosim("inspect", str(trace), check=False)
        assert done.returncode == 0 and "Traceback" not in done.stderr
        report = json.loads(cosim("inspect", "--json", str(trace)).stdout)
        ended = report["metrics"]["completion"]
        assert ended["state"] == "incomplete" and ended["why"] == why and ended["of"] == 600
        assert 100 < ended["steps"] < 600
        assert report["metrics"]["steady_state"] is False
        assert (f"sync metrics (recomputed; incomplete: {ended['steps']} of 600 steps ({why}), "
                "not a steady state; window t in [") in done.stdout
        assert "steady state," not in done.stdout
        _plotted(trace, tmp_path / f"figures-{trace.stem}")


def test_a_plant_without_truth_output_is_named_not_hidden(tmp_path: Path, fmus: Path) -> None:
    # followers 1 (PyPendulum) and 3 (PyStateSpace) map no truth output; 2 does
    scenario = write_scenario(tmp_path / "swapped.toml", SWAPPED.replace("duration = 1.5", "duration = 0.3"))
    done = cosim("reference", str(scenario), "--out", str(tmp_path / "run"))
    said = " over follower 2 only (followers 1, 3 have no truth output)"
    assert "rms(f-f_hat) = " in done.stdout and said in done.stdout
    held = summary(tmp_path / "run")
    assert held["f_error_followers"] == [2] and held["followers_without_truth"] == [1, 3]
    trace = tmp_path / "run" / "trace.mcap"
    assert said in cosim("inspect", str(trace)).stdout
    _plotted(trace, tmp_path / "figures")  # no matplotlib warning ("No artists with labels")
    # fig4 marks those nodes: its text is in the PNG only, so check the figure function itself
    import matplotlib

    from orchestrator.trace.figures import Figures, fig4_f_vs_fhat
    from orchestrator.trace.series import read_trace

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_trace(trace)
    fig = fig4_f_vs_fhat(Figures(data, sorted(data.plant), dict.fromkeys(data.plant, "k"), plt))
    marks = [text.get_text() for ax in fig.axes for text in ax.texts]
    assert marks == ["node 1: no truth output"] * 2 + ["node 3: no truth output"] * 2
    plt.close(fig)
