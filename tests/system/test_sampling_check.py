"""The sampling-period check (docs/PROTOCOL.md §7) against what the simulation does.

Each point is judged twice: by `cosim validate` (the check's verdict, with
sampling_check = "warn" so that it reports instead of refusing) and by a real
`cosim reference` run forced past the check (sampling_check = "off").
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_DIVERGED
from tests.helpers.cosim import cosim

pytestmark = pytest.mark.system

RADIUS = re.compile(r"spectral radius (\S+) \((stable|UNSTABLE);")


def _sets(sets: tuple[str, ...]) -> list[str]:
    return [arg for kv in sets for arg in ("--set", kv)]


def check_verdict(scenario: str, *sets: str) -> tuple[float, bool]:
    """(ρ, stable) as `cosim validate` reports them for the scenario with these --set."""
    done = cosim("validate", scenario, *_sets(sets), "--set", "simulation.sampling_check=warn")
    found = RADIUS.search(done.stdout)
    assert found, done.stdout
    return float(found.group(1)), found.group(2) == "stable"


def simulated_divergence(out: Path, scenario: str, *sets: str) -> bool:
    """Whether `cosim reference`, forced past the check, diverges in 3 simulated seconds: the
    run's own verdict (agents/divergence.py), its exit code and summary.json saying the same."""
    done = cosim("reference", scenario, *_sets(sets), "--set", "simulation.sampling_check=off",
                 "--duration", "3", "--out", str(out), check=False)
    assert done.returncode in (0, EXIT_DIVERGED), done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert bool(summary.get("diverged")) == (done.returncode == EXIT_DIVERGED), summary
    return done.returncode == EXIT_DIVERGED


# (scenario, h, c): c across the boundary the check puts at c ≈ 644 for `paper` at 1 ms, the
# two nearest points within 5 % of it; and h on both sides of the boundary of `default`'s gains
# (1.6 ms), away from the band 1.6-2.5 ms where the linearised loop is unstable but the run
# settles into a bounded oscillation (docs/PROTOCOL.md §7).
POINTS = [
    ("paper", 0.001, 550.0), ("paper", 0.001, 620.0), ("paper", 0.001, 670.0), ("paper", 0.001, 750.0),
    ("default", 0.001, 100.0), ("default", 0.0025, 100.0), ("default", 0.004, 100.0),
]


def test_the_check_predicts_which_runs_diverge(tmp_path: Path) -> None:
    verdicts = []
    for scenario, h, c in POINTS:
        sets = (f"simulation.step={h}", f"control.c={c}")
        radius, stable = check_verdict(scenario, *sets)
        diverged = simulated_divergence(tmp_path / f"{scenario}-{h}-{c}", scenario, *sets)
        verdicts.append((scenario, h, c, radius, stable, diverged))
    assert {stable for *_, stable, _ in verdicts} == {True, False}, verdicts  # both sides sampled
    for scenario, h, c, radius, stable, diverged in verdicts:
        assert stable != diverged, (f"{scenario} at h = {h}, c = {c}: the check says rho = {radius} "
                                    f"but the run {'diverged' if diverged else 'stayed bounded'}")


def _one_line(done: object) -> str:
    lines = done.stderr.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1, lines
    return lines[0]


def test_an_unstable_period_is_refused_in_one_line_before_anything_starts(tmp_path: Path) -> None:
    at_10ms = ("--set", "simulation.step=0.01", "--duration", "0.5")
    for command, extra in (("validate", ()), ("reference", ("--out", str(tmp_path / "ref"))),
                           ("run", ("--out", str(tmp_path / "run")))):
        done = cosim(command, "default", *at_10ms, *extra, check=False)
        assert done.returncode == 2, done.stderr
        line = _one_line(done)
        assert line.startswith(f"cosim {command}: ") and "simulation.sampling_check" in line
        assert "spectral radius 3.33" in line and "UNSTABLE" in line
        # no c helps at Π = 5000 and 10 ms: the line names the period these gains need
        largest_h = float(re.search(r"stable up to h = (\S+) s", line).group(1))
        assert 0.0012 < largest_h < 0.002
    assert not (tmp_path / "ref" / "trace.mcap").exists()
    assert not (tmp_path / "run" / "logs").exists()  # no child was started
    done = cosim("sweep", "default", "--vary", "simulation.step=0.001,0.01", "--duration", "0.5",
                 "--out", str(tmp_path / "sweep"), check=False)
    assert done.returncode == 2 and "h = 0.01 s" in _one_line(done)
    # where a smaller c is stable, the line names the largest: the edge the first test runs across
    done = cosim("validate", "paper", "--set", "simulation.step=0.001", check=False)
    largest_c = float(re.search(r"c is stable (?:from \S+ to|up to) ([0-9.e+]+)",
                                _one_line(done)).group(1))
    assert 620 < largest_c < 670


def test_warn_runs_anyway_and_off_says_nothing(tmp_path: Path) -> None:
    at_10ms = ("default", "--set", "simulation.step=0.01", "--duration", "0.5")
    done = cosim("reference", *at_10ms, "--set", "simulation.sampling_check=warn",
                 "--out", str(tmp_path / "warn"), check=False)
    assert done.returncode in (0, EXIT_DIVERGED)  # it ran, whether or not it diverged
    warnings = [line for line in done.stderr.splitlines() if "spectral radius" in line]
    assert len(warnings) == 1 and warnings[0].startswith("cosim: warning: ")
    assert (tmp_path / "warn" / "trace.mcap").exists()
    done = cosim("reference", *at_10ms, "--set", "simulation.sampling_check=off",
                 "--out", str(tmp_path / "off"), check=False)
    assert done.returncode in (0, EXIT_DIVERGED) and "spectral radius" not in done.stderr + done.stdout
    assert (tmp_path / "off" / "trace.mcap").exists()


def test_the_shipped_scenarios_pass_the_check() -> None:
    for scenario in sorted(p.stem for p in (Path(__file__).parents[2] / "scenarios").glob("*.toml")):
        radius, stable = check_verdict(scenario)
        assert stable and radius < 1.0, (scenario, radius)


def test_sampled_gains_track_default_at_10_ms(tmp_path: Path) -> None:
    """control.gains = "sampled": `default` at h = 10 ms, whose own gains diverge there, tracks
    to under 0.05 rad over the last 5 s of 20 s."""
    sets = ("--set", "simulation.step=0.01", "--set", "control.gains=sampled")
    radius, stable = check_verdict("default", "simulation.step=0.01", "control.gains=sampled")
    assert stable
    cosim("reference", "default", *sets, "--duration", "20", "--out", str(tmp_path / "sampled"))
    summary = json.loads((tmp_path / "sampled" / "summary.json").read_text())
    assert summary["steady_state"] and summary["window"]["from_s"] == 15.0
    assert summary["last_5s"]["max_abs_q_error"] < 0.05, summary["last_5s"]
    in_force = summary["gains"]["in_force"]
    assert in_force["c"] < 100.0 and in_force["lambda"] == 10.0  # chosen for h, not the file's
    assert in_force["adaptation_gain"] < 5000.0


def test_a_distributed_run_with_sampled_gains_equals_the_reference_bit_for_bit(tmp_path: Path) -> None:
    """Every process resolves control.gains = "sampled" from the FMUs itself: the agents'
    controls, and so every plant state, are those of the in-process reference exactly."""
    from tests.helpers.cosim import plant_states

    extra = ["--duration", "1", "--set", "simulation.step=0.01", "--set", "control.gains=sampled"]
    cosim("reference", "default", *extra, "--out", str(tmp_path / "ref"))
    cosim("run", "default", *extra, "--out", str(tmp_path / "run"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 5 * 100
    assert plant_states(tmp_path / "run" / "trace.mcap") == reference
    in_force = json.loads((tmp_path / "run" / "summary.json").read_text())["gains"]["in_force"]
    assert in_force == json.loads((tmp_path / "ref" / "summary.json").read_text())["gains"]["in_force"]


def _plain_ring(tmp_path: Path, followers: int) -> Path:
    """The bench's ring of pendulums without its chords: a loop whose stable c is a narrow
    window away from 0 (issue 34.7)."""
    from orchestrator.bench.measure import ring_with_chords

    edges = [[i, i % followers + 1] for i in range(1, followers + 1)]
    text = re.sub(r"edges = .*\n", f"edges = {edges}\n", ring_with_chords(followers))
    path = tmp_path / f"ring{followers}.toml"
    path.write_text(text)
    return path


def test_the_line_gives_the_stable_range_of_c_and_the_largest_pi(tmp_path: Path) -> None:
    """Issue 31.9: at 2 ms c = 100 is unstable because it is too small for Π, not too large:
    the line gives both ends of the stable c and how far Π may go at this c."""
    done = cosim("validate", "default", "--set", "simulation.step=0.002", check=False)
    assert done.returncode == 2
    found = re.search(r"c is stable from (\S+) to (\S+); at c = 100 adaptation_gain is stable up to "
                      r"([0-9.e+]+)\)", _one_line(done))
    assert found, done.stderr
    low, high, largest_pi = map(float, found.groups())
    assert 100 < low < 200 < 346 < high < 350  # c = 200..346 stable, 20..100 not
    assert 3000 < largest_pi < 5000  # Π = 3000 is stable at c = 100, the scenario's 5000 is not
    for c, stable in ((100, False), (low * 1.01, True), (high * 0.99, True), (high * 1.01, False)):
        assert check_verdict("default", "simulation.step=0.002", f"control.c={c}")[1] == stable, c
    assert check_verdict("default", "simulation.step=0.002",
                         f"control.adaptation_gain={0.99 * largest_pi}")[1]


def test_sampled_gains_on_a_50_follower_ring_pass_their_own_check(tmp_path: Path) -> None:
    """Issue 34.7: the choice was half the largest stable c, below the smallest (ρ = 1.0006),
    and the refusal advised control.gains = "sampled" itself."""
    done = cosim("validate", str(_plain_ring(tmp_path, 50)), "--set", "control.gains=sampled",
                 check=False, timeout=1200.0)  # a few hundred 150×150 eigenproblems, on a loaded machine
    assert done.returncode == 0, done.stderr
    radius, verdict = RADIUS.search(done.stdout).groups()
    assert verdict == "stable" and float(radius) < 1.0


def test_the_children_of_a_run_take_the_sampled_gains_it_chose(tmp_path: Path) -> None:
    """Issue 34.7: every process searched again (52 of them, minutes each on a large ring);
    `cosim run` hands its choice to its children, which take it as it is."""
    from orchestrator.api import child_arguments
    from orchestrator.cli.common import sampled_gains_argument
    from orchestrator.scenario import load

    sets = ["simulation.step=0.01", "control.gains=sampled"]
    scenario = load("default", sets)
    argv = child_arguments(scenario, "r", "unix/x", sets, None, None, None, None, False)
    handed = sampled_gains_argument(argv[argv.index("--sampled-gains") + 1])
    control = scenario.control
    assert handed == (control.c, control.lam, control.adaptation_gain)  # bit for bit (repr)
    # taken as given, not searched again: gains no search would choose come back unchanged
    child = load("default", sets, sampled_gains=(600.0, 7.0, 100.0)).control
    assert (child.c, child.lam, child.adaptation_gain) == (600.0, 7.0, 100.0)
    assert child.table["c"] == 600.0


def test_a_network_past_the_checked_size_runs_unchecked_and_says_why(tmp_path: Path) -> None:
    """Issue 31.23: a 300-follower ring took 131 s in validate, 1000 followers over 600 s."""
    done = cosim("validate", str(_plain_ring(tmp_path, 65)), check=False)
    assert done.returncode == 0, done.stderr
    assert ("sampled loop: not checked (the check linearises at most 64 followers, this network "
            "has 65)") in done.stdout
    assert done.stderr.count("\n") == 1 and "it runs unchecked" in done.stderr
    done = cosim("validate", str(_plain_ring(tmp_path, 65)), "--set", "control.gains=sampled",
                 check=False)
    assert done.returncode == 2 and "at most 64 followers" in _one_line(done)
