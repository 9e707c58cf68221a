"""Scenario loading (orchestrator/scenario/): shipped files, --set, one-line errors."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import SCENARIO_DIR, ScenarioError, load

REPO = Path(__file__).resolve().parents[2]
COSIM = REPO / ".venv" / "bin" / "cosim"


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["default", "paper"])
def test_shipped_scenarios_load(name: str) -> None:
    scenario = load(name)
    assert scenario.name == name
    assert scenario.source == str(SCENARIO_DIR / f"{name}.toml")
    assert scenario.graph.followers == 5
    assert scenario.graph.pinning == (0.0, 0.0, 1.0, 0.0, 0.0)
    assert scenario.steps * scenario.h == pytest.approx(20.0)
    assert scenario.plant(3).parameters["J"] == 1.2
    assert scenario.plant(3).fmu.name == "Pendulum.fmu"
    assert len(scenario.lyapunov_weights()) == 5


def test_paper_scenario_is_the_chapters() -> None:
    control = load("paper").control
    assert (control.c, control.neurons, control.kappa) == (1000.0, 3, 1.5)
    assert load("paper").h == 0.0002


def test_overrides() -> None:
    scenario = load("default", ["control.c=200", "plants.3.parameters.J=1.5"])
    assert scenario.control.c == 200
    assert scenario.document["control"]["c"] == 200  # what the trace's metadata records
    assert scenario.gains() == (10.0, 200.0)
    parameters = scenario.plant(3).parameters
    assert parameters["J"] == 1.5
    assert parameters["damping"] == 0.7  # the other parameters of plant 3 stay
    assert load("default").plant(3).parameters["J"] == 1.2  # the file is untouched


def test_duration_seed_loss_arguments() -> None:
    scenario = load("default", duration=5.0, seed=7, loss=0.25)
    assert scenario.steps == 5000 and scenario.seed == 7
    assert scenario.link(1, 2).p == 0.25


def test_theorem_gains_and_local_weights() -> None:
    scenario = load("default", ["control.gains=theorem", "control.lyapunov_weights=local"])
    lam, c = scenario.gains()
    assert lam == pytest.approx(0.33108963683030085)
    assert c == pytest.approx(14.381038916592784)
    np.testing.assert_array_equal(scenario.lyapunov_weights(), np.ones(5))


BAD: dict[str, tuple[str, list[str]]] = {
    # case: (file text, fragments the message must hold besides the file name)
    "unknown key": ("[control]\nkapa = 1.0\n", ["control.kapa", "did you mean 'kappa'"]),
    "wrong type": ('[control]\nc = "big"\n', ["control.c", "expected float"]),
    "step zero": ("[simulation]\nstep = 0.0\n", ["simulation.step", "> 0"]),
    "step negative": ("[simulation]\nstep = -0.001\n", ["simulation.step"]),
    "not whole periods": (
        "[simulation]\nstep = 0.001\nduration = 0.0015\n", ["simulation.duration", "whole number"]
    ),
    "unreachable": (
        "[graph]\nfollowers = 3\nedges = [[1, 2]]\npinned = { 1 = 1.0, 3 = 0.0 }\n",
        ["graph", "follower(s) 3 cannot be reached"],
    ),
    "no pinned node": ("[graph]\npinned = { 3 = 0.0 }\n", ["graph", "no follower is pinned"]),
    "missing node": (
        "[graph]\nfollowers = 3\nedges = [[1, 2], [2, 3], [3, 7]]\npinned = { 1 = 1.0 }\n",
        ["graph.edges", "node 7", "1..3"],
    ),
    "self loop": (
        "[graph]\nedges = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [2, 2]]\n",
        ["graph.edges", "self loop [2, 2]"],
    ),
    "duplicate edge": (
        "[graph]\nedges = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [1, 2]]\n",
        ["graph.edges", "duplicate edge [1, 2]"],
    ),
    "probability": ("[links.default]\np = 1.5\n", ["links.default.p", "outside [0, 1]"]),
    "edge probability": ('[links."1->2"]\np_good_bad = -0.1\n', ["links.1->2.p_good_bad"]),
    "negative delay": ("[links.default]\ndelay = -1\n", ["links.default.delay", "≥ 0"]),
    "bad toml": ("[control\n", ["not valid TOML"]),
    # issue 16, item 2: each of these passed validation (or crashed in it) before
    "duration inf in the file": ("[simulation]\nduration = inf\n", ["simulation.duration", "finite"]),
    "too many periods": ("[simulation]\nstep = 1e-300\nduration = 1e300\n",
                         ["simulation.duration", "too many"]),
    "weight nan": ("[graph]\nweights = nan\n", ["graph.weights", "finite number, got nan"]),
    "one weight inf": ("[graph]\nweights = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, inf]\n", ["graph.weights"]),
    "pinning gain inf": ("[graph]\npinned = { 3 = inf }\n", ["graph.pinned.3", "finite gain"]),
    "pinning gain nan": ("[graph]\npinned = { 3 = nan }\n", ["graph.pinned.3", "finite gain"]),
    "pinned superscript digit": ('[graph]\npinned = { "³" = 1.0 }\n',
                                 ["graph.pinned", "'³' is not a follower 1..5"]),
    "plant arabic-indic digit": ('[plants."٣"]\nfmu = "x.fmu"\n', ["plants.٣", "not a follower"]),
    "map value not a string": ('[plants.default]\nmap = { torque = 1, position = "q", velocity = "qd" }\n',
                               ["plants.default.map.torque", "(a string) or { name, scale, offset }, got 1"]),
    "fmu path with a NUL": ('[plants.default]\nfmu = "a\\u0000b.fmu"\n', ["plants.default.fmu", "NUL"]),
    "number too large for a float": ("[control]\nc = 1" + "0" * 400 + "\n", ["control.c", "finite number"]),
    "seed negative": ("[simulation]\nseed = -1\n", ["simulation.seed", "≥ 0, got -1"]),
    "step deadline inf": ("[simulation]\nstep_deadline = inf\n", ["simulation.step_deadline", "finite"]),
    "step deadline nan": ("[simulation]\nstep_deadline = nan\n", ["simulation.step_deadline", "finite"]),
    "step deadline beyond a day": ("[simulation]\nstep_deadline = 1e300\n",
                                   ["simulation.step_deadline", "at most 86400 s"]),
    "followers beyond processes": ("[graph]\nfollowers = 1001\n", ["graph.followers", "1..1000"]),
    "neurons beyond memory": ("[control]\nneurons = 10000000000\n", ["control.neurons", "1..100000"]),
    "jitter beyond 64 bits": ("[links.default]\njitter = 9223372036854775807\n", ["links.default.jitter"]),
    "leader m0 zero": ("[leader]\nm0 = 0.0\n", ["leader.m0", "> 0"]),
    "leader m0 integer zero": ("[leader]\nm0 = 0\n", ["leader.m0", "> 0"]),
    "leader m0 negative": ("[leader]\nm0 = -1.0\n", ["leader.m0", "> 0"]),
    "leader period zero": ('[leader]\nsignal = "square"\nperiod = 0.0\n', ["leader.period", "> 0"]),
    "leader sharpness zero": ('[leader]\nsignal = "square"\nsharpness = 0.0\n', ["leader.sharpness"]),
    "leader beta nan": ("[leader]\nbeta = nan\n", ["leader.beta", "finite number"]),
    "leader K1 inf": ("[leader]\nK1 = inf\n", ["leader.K1", "finite number"]),
    "leader d0 -inf": ("[leader]\nd0 = -inf\n", ["leader.d0", "finite number"]),
    "leader amplitude nan": ("[leader]\namplitude = nan\n", ["leader.amplitude", "finite number"]),
    "leader amplitudes of strings": ('[leader]\namplitudes = ["a", "b"]\n',
                                     ["leader.amplitudes", "a list of finite numbers"]),
    "leader frequencies with inf": ("[leader]\nfrequencies = [1.0, inf]\n", ["leader.frequencies"]),
    "leader phases of booleans": ("[leader]\nphases = [true, false]\n", ["leader.phases"]),
    "leader sines of unequal lengths": ('[leader]\nsignal = "sines"\namplitudes = [1.0]\n',
                                        ["leader", "as long as each other", "1, 2, 2"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_and_key(tmp_path: Path, case: str) -> None:
    text, fragments = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message


@pytest.mark.parametrize("encoding", ["latin-1", "utf-16"])
def test_scenario_file_not_utf8_refused(tmp_path: Path, encoding: str) -> None:
    """TOML is UTF-8; a file saved otherwise used to end in a UnicodeDecodeError traceback."""
    path = tmp_path / "bad.toml"
    path.write_bytes('name = "café"\n'.encode(encoding))
    with pytest.raises(ScenarioError) as info:
        load(str(path))
    assert str(info.value).startswith(f"{path}: not UTF-8 text (byte ")


def test_negative_seed_argument_refused() -> None:
    with pytest.raises(ScenarioError, match=r"simulation\.seed: must be ≥ 0, got -1"):
        load("default", seed=-1)


def test_every_numeric_default_refuses_nan_and_infinity() -> None:
    """Each float key of the schema, by --set: NaN and ±inf are refused naming the key."""
    from orchestrator.scenario import DEFAULTS

    keys = [f"{section}.{key}" for section, table in DEFAULTS.items() if isinstance(table, dict)
            for key, value in table.items() if isinstance(value, float)]
    keys += [f"links.default.{key}" for key, value in DEFAULTS["links"]["default"].items()
             if isinstance(value, float)]
    assert len(keys) > 20
    for key in keys:
        for value in ("nan", "inf", "-inf"):
            with pytest.raises(ScenarioError, match=rf"{key}: must be a finite number, got"):
                load("default", [f"{key}={value}"])


def test_bad_override_names_it() -> None:
    with pytest.raises(ScenarioError, match=r"--set control\.kapa=1: control\.kapa: unknown key"):
        load("default", ["control.kapa=1"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        load("default", ["control.c"])


def test_unknown_scenario_name() -> None:
    with pytest.raises(ScenarioError, match=r"no such scenario \(known: .*default.*paper"):
        load("nonesuch")


def test_pinned_table_replaces_the_default(tmp_path: Path) -> None:
    path = _write(tmp_path, "[graph]\npinned = { 1 = 1.0 }\n", "pin1.toml")
    assert load(str(path)).graph.pinning == (1.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("command", ["validate", "reference"])
def test_cli_bad_scenario_one_line_exit_2(tmp_path: Path, command: str) -> None:
    path = _write(tmp_path, "[control]\nkapa = 1.0\n")
    argv = [str(COSIM), command, str(path)]
    if command == "reference":
        argv += ["--out", str(tmp_path / "run")]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert lines[0] == (
        f"cosim {command}: {path}: control.kapa: unknown key (did you mean 'kappa'?)"
    )
    assert not (tmp_path / "run" / "trace.mcap").exists()


# --loss composes with the link settings ("Every figure a user reads is true", item 1)

COMPOSED_LINKS = """
[links.default]
delay = 2
jitter = 1
[links."3->4"]
p = 0.5
delay = 4
"""


def test_loss_sets_only_the_bernoulli_probability(tmp_path: Path) -> None:
    scenario = load(str(_write(tmp_path, COMPOSED_LINKS, "links.toml")), loss=0.3)
    default, edge = scenario.link(1, 2), scenario.link(3, 4)
    assert (default.model, default.p, default.delay, default.jitter) == ("bernoulli", 0.3, 2, 1)
    assert (edge.model, edge.p, edge.delay, edge.jitter) == ("bernoulli", 0.3, 4, 1)  # its table stays
    assert scenario.link(0, 3).delay == 2  # the leader's link too
    assert "3->4" in scenario.document["links"]  # what the trace's metadata records


def test_loss_after_set_and_equal_to_setting_p() -> None:
    """--loss wins over the file and --set for p only, and is exactly `--set links.default.p`."""
    flag = load("default", ["links.default.delay=3"], loss=0.2)
    by_hand = load("default", ["links.default.delay=3", "links.default.p=0.2"])
    assert flag.links == by_hand.links
    assert flag.link(4, 2).delay == 3


@pytest.mark.parametrize(("text", "link"), [
    ('[links.default]\nmodel = "gilbert_elliott"\n', "links.default"),
    ('[links."3->4"]\nmodel = "gilbert_elliott"\np_good_bad = 0.1\n', "links.3->4"),
])
def test_loss_refused_on_a_gilbert_elliott_link(tmp_path: Path, text: str, link: str) -> None:
    path = _write(tmp_path, text, "ge.toml")
    with pytest.raises(ScenarioError) as info:
        load(str(path), loss=0.1)
    message = str(info.value)
    assert message.startswith(f"{path}: --loss 0.1: {link} is a gilbert_elliott link")
    assert "\n" not in message
    load(str(path))  # without --loss the scenario is fine


def test_loss_refused_through_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from orchestrator.cli import main

    path = _write(tmp_path, '[links."2->3"]\nmodel = "gilbert_elliott"\n', "ge.toml")
    assert main(["validate", str(path), "--loss", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "links.2->3 is a gilbert_elliott link" in err[0]


# simulation.metrics_window (item 2)

def test_metrics_window_is_a_documented_setting(tmp_path: Path) -> None:
    from orchestrator.scenario import DEFAULTS

    assert DEFAULTS["simulation"]["metrics_window"] == 5.0
    assert load("default").simulation.metrics_window == 5.0
    assert load("default", ["simulation.metrics_window=2"]).simulation.metrics_window == 2.0
    flag = load("default", ["simulation.metrics_window=2"], metrics_window=0.5)
    assert flag.simulation.metrics_window == 0.5  # the flag is applied last, as --duration
    assert flag.document["simulation"]["metrics_window"] == 0.5  # so the trace records it
    path = _write(tmp_path, "[simulation]\nmetrics_window = 1.5\n", "w.toml")
    assert load(str(path)).simulation.metrics_window == 1.5


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_metrics_window_refused(value: float) -> None:
    with pytest.raises(ScenarioError, match=r"simulation\.metrics_window: must be finite and > 0"):
        load("default", metrics_window=value)


@pytest.mark.parametrize("value", [float("inf"), float("nan")])
def test_non_finite_duration_refused(value: float) -> None:
    """inf used to end in an OverflowError traceback."""
    with pytest.raises(ScenarioError, match=r"simulation\.duration: must be finite and > 0"):
        load("default", duration=value)


# relative FMU paths (item 4)

def test_relative_fmu_is_relative_to_the_scenario_file(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "mine"
    folder.mkdir()
    path = _write(folder, '[plants.default]\nfmu = "MyArm.fmu"\n[plants.2]\nfmu = "sub/Other.fmu"\n',
                  "my.toml")
    monkeypatch.chdir(tmp_path)  # neither the checkout nor the file's folder
    folder = folder.resolve()  # the loader resolves the folder as the OS walks it
    scenario = load("mine/my.toml")
    assert scenario.plant(1).fmu == folder / "MyArm.fmu"
    assert scenario.plant(2).fmu == folder / "sub" / "Other.fmu"
    assert load(str(path)).plant(1).fmu == folder / "MyArm.fmu"  # absolute source, same answer
    assert load("mine/../mine/my.toml").plant(1).fmu == folder / "MyArm.fmu"


def test_default_fmu_relative_to_the_repository_and_set_to_the_cwd(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _write(tmp_path, 'name = "bare"\n', "bare.toml")  # no fmu: the built-in default
    monkeypatch.chdir(tmp_path)
    assert load(str(path)).plant(1).fmu == REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu"
    scenario = load(str(path), ["plants.2.fmu=here/Arm.fmu"])
    assert scenario.plant(2).fmu == tmp_path.resolve() / "here" / "Arm.fmu"
    assert scenario.plant(1).fmu == REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu"
    absolute = tmp_path / "abs.fmu"
    assert load(str(path), [f'plants.3.fmu="{absolute}"']).plant(3).fmu == absolute


@pytest.mark.parametrize("name", ["default", "paper"])
def test_shipped_scenarios_name_the_built_fmu(name: str, fmus: Path) -> None:
    assert load(name).plant(1).fmu.resolve() == (fmus / "fmi2" / "Pendulum.fmu").resolve()


def test_own_fmu_next_to_own_scenario_validates(tmp_path: Path, fmus: Path) -> None:
    """As docs/PLANTS.md says: MyArm.fmu next to my.toml, in the user's own folder, from anywhere."""
    import shutil

    folder = tmp_path / "project"
    folder.mkdir()
    shutil.copy(fmus / "fmi2" / "Pendulum.fmu", folder / "MyArm.fmu")
    _write(folder, 'name = "mine"\n[plants.default]\nfmu = "MyArm.fmu"\n', "my.toml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    result = subprocess.run([str(COSIM), "validate", "../project/my.toml"], capture_output=True,
                            text=True, timeout=60, cwd=elsewhere)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("../project/my.toml: ok")


def test_three_follower_helper_scenario_loads(tmp_path: Path, fmus: Path) -> None:
    """The system tests' scenario is written outside the checkout; its FMU path must hold."""
    from orchestrator.scenario.plants import check_plants
    from tests.helpers.cosim import THREE_FOLLOWERS, write_scenario

    scenario = load(str(write_scenario(tmp_path / "three.toml", THREE_FOLLOWERS)))
    check_plants(scenario)
    assert scenario.plant(3).fmu.name == "FrictionPendulum.fmu"


def test_extends_changes_only_what_differs(tmp_path: Path) -> None:
    """A file that extends another (by name, then by a path relative to itself) keeps the rest."""
    (tmp_path / "sub").mkdir()
    _write(tmp_path / "sub", 'extends = "default"\nname = "base"\n[control]\nc = 50.0\n', "base.toml")
    child = _write(tmp_path, 'extends = "sub/base.toml"\nname = "child"\n'
                              '[simulation]\nduration = 2.0\n[graph.pinned]\n"1" = 2.0\n', "child.toml")
    scenario, default = load(str(child)), load("default")
    assert (scenario.name, scenario.control.c, scenario.steps) == ("child", 50.0, 2000)
    assert scenario.graph.pinning == (2.0, 0.0, 0.0, 0.0, 0.0)  # pinned replaced whole, as over defaults
    assert scenario.control.adaptation_gain == default.control.adaptation_gain
    assert scenario.graph.edges == default.graph.edges
    assert "extends" not in scenario.document  # resolved: whole without its parents


@pytest.mark.parametrize(("text", "expected"), [
    ('extends = "nosuch"', "extends: nosuch: no such scenario"),
    ('extends = "gone.toml"', "no such scenario file"),
    ("extends = 3", "extends: expected the name or path of a scenario"),
    ('extends = "loop.toml"', "extends itself (loop.toml -> loop.toml)"),
])
def test_bad_extends_is_one_line(tmp_path: Path, text: str, expected: str) -> None:
    path = _write(tmp_path, text + "\n", "loop.toml")
    with pytest.raises(ScenarioError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        load(str(path))


def test_validate_print_is_the_resolved_scenario(tmp_path: Path) -> None:
    """`validate --print` writes TOML that, read back, is the same scenario: extends, --set and
    the shortcut flags applied."""
    child = _write(tmp_path, 'extends = "default"\n[control]\nc = 50.0\n', "child.toml")
    done = subprocess.run([str(COSIM), "validate", str(child), "--print", "--set", "control.lambda=7",
                           "--loss", "0.2", "--duration", "3"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    printed = _write(tmp_path, done.stdout, "printed.toml")
    again = load(str(printed))
    assert "extends" not in done.stdout
    assert (again.control.c, again.control.lam, again.steps) == (50.0, 7.0, 3000)
    assert again.document == load(str(child), overrides=["control.lambda=7"], loss=0.2,
                                  duration=3).document


def test_trace_metadata_holds_the_resolved_scenario(tmp_path: Path) -> None:
    from orchestrator.trace.reader import read_metadata
    from tests.helpers.cosim import make_trace

    # c = 200: the sampling check refuses c = 50 at lambda = 7 (the weights' loop, docs/PROTOCOL.md §7)
    child = _write(tmp_path, 'extends = "default"\n[control]\nc = 200.0\n', "child.toml")
    trace = make_trace(tmp_path / "run", "reference", str(child), "--duration", "0.05",
                       "--set", "control.lambda=7")
    assert read_metadata(trace)["scenario"] == load(str(child), overrides=["control.lambda=7"],
                                                    duration=0.05).document


def test_an_integer_for_a_real_key_is_recorded_as_a_real(tmp_path: Path) -> None:
    """`--set control.c=101` or `c = 101` in a file: the scenario record says 101.0, as the
    default's type does, so `cosim diff` of two runs compares like with like."""
    from_set = load("default", ["control.c=101"])
    path = _write(tmp_path, 'extends = "default"\n[control]\nc = 101\n', "int.toml")
    from_file = load(str(path))
    for scenario in (from_set, from_file):
        assert scenario.document["control"]["c"] == 101.0
        assert isinstance(scenario.document["control"]["c"], float)
    assert isinstance(from_set.document["graph"]["followers"], int)  # an integer key stays one
