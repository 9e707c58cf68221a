"""A plant served by a device (plants.N.device, docs/WIRE.md §8): `cosim device`, and
tests/conformance/conformance_device.py written from docs/WIRE.md alone, each give a run equal
to `cosim reference` bit for bit, lossless and lossy; a late device's missed deadline is
recorded and the run goes on; a silent one is named in one line and the run ends cleanly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

from orchestrator.bus.topics import topic_kind
from orchestrator.cli import main
from orchestrator.trace.reader import TraceContents, iter_records
from tests.helpers.cosim import REPO, cosim, make_trace

DURATION = "0.3"
# every run's and the references' (the same keys: `cosim diff` says "configured the same"); the
# lossless conformance run answers one step later than this
DEADLINE = ["--set", "plants.2.device=true", "--set", "plants.2.device_deadline=0.25"]
TIMEOUT_S = 180.0  # generous: the machine is shared
DEVICE = REPO / "tests" / "conformance" / "conformance_device.py"
SCHEMAS = REPO / "orchestrator" / "bus" / "wire"
FMU = REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu"

pytestmark = pytest.mark.usefixtures("fmus")


@pytest.fixture(scope="module")
def references(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """`cosim reference` of default, lossless and lossy, with the same scenario keys."""
    out = tmp_path_factory.mktemp("references")
    return {name: make_trace(out / name, "reference", "default", "--duration", DURATION,
                             *DEADLINE, *options)
            for name, options in (("lossless", []), ("lossy", ["--loss", "0.2"]))}


def _cosim(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


def run_with_external_device(out: Path, options: list[str], device: list[str]
                             ) -> tuple[int, str, str]:
    """`cosim run default --external plant-2`, and the device started from its join line:
    ``device``, the command line, followed by its join options. The run's exit code and stderr,
    and the device's output."""
    run = subprocess.Popen(_cosim("run", "default", "--external", "plant-2", "--duration", DURATION,
                                  "--out", str(out), *options), cwd=REPO, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        assert run.stderr is not None
        lines = []
        while not lines or "external plant-2:" not in lines[-1]:  # said before any step
            lines.append(run.stderr.readline())
            assert lines[-1], f"cosim run ended without saying how to join: {lines}"
        words = lines[-1].split()
        endpoint, run_id = words[words.index("at") + 1], words[words.index("run") + 1]
        password = words[words.index("password") + 2]
        assert words[words.index("user") + 1] == "plant-2,"
        assert Path(password).stat().st_mode & 0o077 == 0  # readable by this user only
        joined = subprocess.run([*device, "--endpoint", endpoint, "--run-id", run_id,
                                 "--password-file", password], cwd=REPO, capture_output=True,
                                text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
        code = run.wait(timeout=TIMEOUT_S)
        return code, "".join(lines) + run.stderr.read(), joined.stderr
    finally:
        if run.poll() is None:
            run.kill()


def conformance_device(*extra: str) -> list[str]:
    return [sys.executable, str(DEVICE), "--plant", "2", "--schemas", str(SCHEMAS),
            "--fmu", str(FMU), *extra]


def assert_identical(trace: Path, reference: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["diff", str(trace), str(reference)]) == 0, capsys.readouterr().out
    said = capsys.readouterr().out
    assert "identical" in said and "configured the same" in said, said


def device_messages(trace: Path) -> dict[str, list[dict]]:
    """The device's traffic in the trace, by kind, each message checked against its schema."""
    validators = {kind: jsonschema.Draft202012Validator(json.loads(
        (SCHEMAS / f"{kind}.schema.json").read_text()))
        for kind in ("plant_torque", "device_state", "device_latency")}
    found: dict[str, list[dict]] = {kind: [] for kind in validators}
    for topic, record in iter_records(trace, TraceContents()):
        if (kind := topic_kind(topic)) in validators:
            message = json.loads(record.data)
            validators[kind].validate(message)
            found[kind].append(message)
    return found


def test_cosim_run_starts_cosim_device_and_equals_the_reference(
        tmp_path: Path, references: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """With the key alone, `cosim run` starts `cosim device --plant 2` itself: a process of its
    own that answers every torque, each answer's latency recorded."""
    out = tmp_path / "run"
    done = cosim("run", "default", *DEADLINE, "--duration", DURATION,
                 "--out", str(out), check=False)
    assert done.returncode == 0, done.stderr
    assert_identical(out / "trace.mcap", references["lossless"], capsys)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"]["complete"]
    [device] = summary["devices"]
    steps = round(float(DURATION) / 0.001)
    assert device["name"] == "plant-2" and device["latency_us"]["steps"] == steps
    assert device["latency_us"]["max"] > 0 and device["deadline_s"] == 0.25
    traffic = device_messages(out / "trace.mcap")
    assert [m["step"] for m in traffic["device_state"]] == list(range(steps + 1))
    assert [m["step"] for m in traffic["plant_torque"]] == list(range(steps))
    latencies = traffic["device_latency"]
    assert [m["step"] for m in latencies] == list(range(steps))
    assert device["missed"] == sum(m["missed"] for m in latencies)  # every miss is in the trace
    rows = {row["name"]: row for row in json.loads(
        cosim("inspect", "--json", str(out / "trace.mcap")).stdout)["metadata"]["participants"]}
    assert rows["plant-2"]["argv"][:1] == ["device"] and not rows["plant-2"].get("external")
    report = cosim("inspect", str(out / "trace.mcap")).stdout
    assert "device plant-2: latency p50 " in report and f"of {steps} steps missed" in report


def test_cosim_device_joins_a_lossy_run_by_hand(tmp_path: Path, references: dict[str, Path],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """`cosim device --plant 2`, started from the join line of `cosim run --external plant-2`."""
    out = tmp_path / "run"
    code, said, device = run_with_external_device(
        out, ["--loss", "0.2", *DEADLINE],
        _cosim("device", "default", "--plant", "2", "--duration", DURATION, "--loss", "0.2",
               *DEADLINE))
    assert code == 0, said + device
    assert_identical(out / "trace.mcap", references["lossy"], capsys)
    metadata = json.loads(cosim("inspect", "--json", str(out / "trace.mcap")).stdout)["metadata"]
    assert metadata["recording"]["complete"]
    rows = {row["name"]: row for row in metadata["participants"]}
    assert rows["plant-2"]["external"] is True


@pytest.mark.parametrize("options", [[], ["--loss", "0.2"]], ids=["lossless", "lossy"])
def test_the_conformance_device_gives_the_reference_bit_for_bit(
        tmp_path: Path, options: list[str], references: dict[str, Path],
        capsys: pytest.CaptureFixture[str]) -> None:
    """Written from docs/WIRE.md alone. Lossless, it answers step 5 late, past its deadline but
    within the step deadline: the miss is said once, recorded, and the run is still the
    reference's."""
    out = tmp_path / "run"
    late = ["--late-at", "5", "--late-s", "0.6"] if not options else []
    code, said, device = run_with_external_device(out, [*options, *DEADLINE],
                                                  conformance_device(*late))
    assert code == 0, said + device
    assert_identical(out / "trace.mcap", references["lossy" if options else "lossless"], capsys)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"]["complete"], summary["recording"]
    [record] = summary["devices"]
    if late:
        # said once, at the first miss: step 5's, unless the loaded machine made one before it
        assert said.count("plant-2 missed its 250 ms deadline at step ") == 1, said
        assert 5 in record["missed_steps"]
        [miss] = [m for m in device_messages(out / "trace.mcap")["device_latency"] if m["step"] == 5]
        assert miss["missed"] is True and miss["latency_s"] >= 0.6


@pytest.mark.parametrize(("option", "line"), [
    ("--silent-at", "plant-2 sent no state for step 11 within the 1 s step deadline (silent, or hung?)"),
    ("--wrong-step-at", "plant-2 sent the state of step 12 while step 11's was due"),
], ids=["silent", "wrong step"])
def test_a_silent_or_wrong_device_is_named_in_one_line_and_the_run_ends_cleanly(
        tmp_path: Path, option: str, line: str) -> None:
    """At step 10 it stops answering (its session and token stay), or answers with the state of
    another step: the orchestrator names it in one line (at the step deadline, or at once), the
    run ends with exit 1, and the recording is complete up to there."""
    out = tmp_path / "run"
    code, said, _device = run_with_external_device(
        out, ["--set", "simulation.step_deadline=1"], conformance_device(option, "10"))
    assert code == 1, said
    assert said.strip().splitlines()[-1] == (
        f"cosim run: orchestrator exited with code 1: cosim orchestrator: {line}"), said
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"]["complete"], summary["recording"]
    assert summary["steps"] == 11
