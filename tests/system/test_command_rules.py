"""Commands that behave alike: build-fmu from outside the checkout, credentials into a folder
that holds some, --realtime-policy without --realtime, and an option the subcommand lacks."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

from tests.helpers.cosim import REPO

FMUS = ("fmi2/Pendulum.fmu", "fmi3/Pendulum.fmu", "fmi2/FrictionPendulum.fmu", "fmi3/FrictionPendulum.fmu",
        "fmi2/PendulumME.fmu", "fmi3/PendulumME.fmu", "fmi2/Gear.fmu", "fmi3/Gear.fmu",
        "pythonfmu/PyPendulum.fmu", "pythonfmu3/PyStateSpace.fmu", "pythonfmu3/PyArmStop.fmu")


def cosim_in(cwd: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """`cosim ARGS` run from CWD, this checkout's code (as an installed `cosim` would be)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def refused(cwd: Path, *args: str) -> str:
    done = cosim_in(cwd, *args)
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


def test_build_fmu_outside_the_checkout_builds_into_out_and_prints_absolute_paths(tmp_path: Path) -> None:
    done = cosim_in(tmp_path, "build-fmu", "--out", "mine", timeout=900)
    assert done.returncode == 0, done.stderr
    printed = done.stdout.split()
    assert printed == [str(tmp_path / "mine" / name) for name in FMUS]
    assert all(Path(p).is_file() for p in printed)


def test_build_fmu_by_default_builds_where_the_scenarios_look(tmp_path: Path, fmus: Path) -> None:
    done = cosim_in(tmp_path, "build-fmu", timeout=900)  # up to date after the fixture: nothing built
    assert done.returncode == 0, done.stderr
    own = [str(REPO / "build" / "fmus" / name) for name in FMUS]
    # into the checkout, the geared arm's SSP too, packed from scenarios/ssp/ with its FMUs
    own.insert(FMUS.index("fmi3/Gear.fmu") + 1, str(REPO / "build" / "ssp" / "GearedArm.ssp"))
    assert done.stdout.split() == own
    assert list(tmp_path.iterdir()) == []  # nothing in the folder it was run from


def test_credentials_into_a_folder_that_holds_some_need_force(tmp_path: Path) -> None:
    out = tmp_path / "creds"
    assert cosim_in(tmp_path, "credentials", "--out", str(out)).returncode == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    before = (out / "users").read_text()
    line = refused(tmp_path, "credentials", "--out", str(out))
    assert f"--out {out}: already holds credentials (users and 8 password files); use --force" in line
    assert (out / "users").read_text() == before  # nothing replaced
    assert cosim_in(tmp_path, "credentials", "--out", str(out), "--force").returncode == 0
    assert (out / "users").read_text() != before


def test_realtime_policy_without_realtime_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    line = refused(REPO, "run", "--realtime-policy", "abort", "--duration", "0.1", "--out", str(out))
    assert "--realtime-policy abort: only with --realtime" in line
    assert not out.exists()
    assert "--realtime-policy skip: only with --realtime" in refused(
        REPO, "orchestrator", "--realtime-policy", "skip", "--run-id", "x", "--endpoint", "tcp/127.0.0.1:1")


def test_an_option_the_subcommand_lacks_names_the_subcommand_and_its_help() -> None:
    line = refused(REPO, "reference", "--realtime")
    assert line.startswith("cosim reference: unrecognized arguments: --realtime (see cosim reference --help")
    assert "--realtime is an option of cosim run" in line
    assert refused(REPO, "fmu", "info", "x.fmu", "--nope") == \
        "cosim fmu info: unrecognized arguments: --nope (see cosim fmu info --help)"
