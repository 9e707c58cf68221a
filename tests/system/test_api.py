"""The Python API (orchestrator/api.py): the runs the command line makes, as functions, with the
summary and the tables of `cosim export` as DataFrames (issue 28, item 6)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from orchestrator import api
from tests.helpers.cosim import REPO, cosim, summary

RUN = {"duration": 0.3, "loss": 0.2, "seed": 3, "overrides": {"control.c": 200}}
RUN_ARGS = ["--duration", "0.3", "--loss", "0.2", "--seed", "3", "--set", "control.c=200"]


def guide_example() -> str:
    """The Python API's example, as printed in docs/VIEWING.md ("From Python")."""
    text = (REPO / "docs" / "VIEWING.md").read_text()
    section = text.split("<!-- the example of tests/system/test_api.py -->", 1)[1]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)[0]


def same_but_wall_time(a: dict, b: dict) -> None:
    assert {k: v for k, v in a.items() if k != "wall_time_s"} == {
        k: v for k, v in b.items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def in_memory(fmus: Path) -> api.Run:
    return api.reference("default", **RUN)


def test_the_guides_example_runs_as_written(fmus: Path, capsys: pytest.CaptureFixture[str]) -> None:
    example = guide_example()
    namespace: dict = {}
    exec(compile(example, "docs/VIEWING.md", "exec"), namespace)  # noqa: S102 - the guide's own code
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("ok ")
    run = namespace["run"]
    assert float(printed[0].split()[1]) == run.summary["last_5s"]["max_abs_q_error"]
    assert list(namespace["states"].columns) == ["t", "node", "step", "q", "qd"]
    assert len(namespace["states"]) == 5 * 2000
    # 20 % loss on every link: both fates, in about those shares
    counts = namespace["fates"].groupby("fate").size()
    assert 0.15 < counts["dropped"] / counts.sum() < 0.25


def test_reference_runs_in_this_process(fmus: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_child(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("api.reference started a process")

    monkeypatch.setattr(subprocess.Popen, "__init__", no_child)
    run = api.reference("default", duration=0.05)
    assert run.code == 0 and run.trace is None and len(run.tables.states) == 5 * 50


def test_reference_gives_what_the_command_writes(in_memory: api.Run, tmp_path: Path) -> None:
    """The summary is summary.json's; the tables are `cosim export`'s, whether the run wrote a
    trace or not, and `load_trace` reads the same tables back."""
    cosim("reference", "default", *RUN_ARGS, "--out", str(tmp_path / "cli"))
    same_but_wall_time(in_memory.summary, summary(tmp_path / "cli"))
    written = api.reference("default", **RUN, out=tmp_path / "api")
    assert written.trace == tmp_path / "api" / "trace.mcap" and written.summary_path is not None
    same_but_wall_time(written.summary, summary(tmp_path / "api"))
    cosim("export", str(tmp_path / "cli" / "trace.mcap"), "--out", str(tmp_path / "csv"))
    loaded = api.load_trace(tmp_path / "cli")
    assert in_memory.tables.names == written.tables.names == loaded.names == sorted(
        p.stem for p in (tmp_path / "csv").glob("*.csv"))
    for name in loaded.names:
        exported = pd.read_csv(tmp_path / "csv" / f"{name}.csv")
        if "step" in exported.columns:
            exported = exported.sort_values([c for c in ("step", "node") if c in exported.columns],
                                            kind="stable").reset_index(drop=True)
        for tables in (in_memory.tables, written.tables, loaded):  # link columns by source
            table = tables.table(name)
            assert sorted(table.columns) == sorted(exported.columns)
            pd.testing.assert_frame_equal(table, exported[table.columns], check_dtype=False, obj=name)


def test_the_link_fates_are_the_controls_links(in_memory: api.Run) -> None:
    fates, controls = in_memory.tables.link_fates, in_memory.tables.controls
    assert list(fates.columns) == ["t", "step", "receiver", "source", "fate", "age"]
    # one row per in-link (7 edges and the pinning link) per step
    assert len(fates) == 8 * 300
    row = fates[(fates.step == 120) & (fates.receiver == 3) & (fates.source == 0)].iloc[0]
    control = controls[(controls.step == 120) & (controls.node == 3)].iloc[0]
    assert row.fate == control["link_0_fate"] and row.t == control["t"]
    assert set(fates.fate) == {"delivered", "dropped"}


def test_a_distributed_run_gives_its_references_tables(in_memory: api.Run, fmus: Path) -> None:
    run = api.distributed("default", **RUN)
    assert run.code == 0, run.problem
    assert run.trace is None  # its temporary folder is gone; its tables were read first
    assert run.summary["mode"] == "distributed" and run.summary["recording"]["complete"] is True
    for name in in_memory.tables.names:
        pd.testing.assert_frame_equal(run.tables.table(name), in_memory.tables.table(name), obj=name)


@pytest.mark.parametrize("call, argv", [
    (lambda: api.reference("no-such-scenario"), ["reference", "no-such-scenario"]),
    (lambda: api.reference("default", overrides=["control.nope=1"]),
     ["reference", "default", "--set", "control.nope=1"]),
    (lambda: api.reference("default", overrides={"graph.followers": 0}),
     ["reference", "default", "--set", "graph.followers=0"]),
    (lambda: api.reference("default", loss=1.5), ["reference", "default", "--loss", "1.5"]),
    (lambda: api.distributed("default", realtime_policy="skip"),
     ["run", "default", "--realtime-policy", "skip"]),
])
def test_bad_input_is_one_exception_with_the_commands_line(call: object, argv: list[str], fmus: Path) -> None:
    with pytest.raises(api.InputError) as raised:
        call()  # type: ignore[operator]
    done = cosim(*argv, check=False)
    assert done.returncode == 2
    assert done.stderr == f"cosim {argv[0]}: {raised.value}\n"


def test_load_trace_refuses_what_is_no_trace_in_one_line(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    (tmp_path / "text.mcap").write_text("not a trace\n")
    for path in (tmp_path / "none.mcap", fifo, tmp_path / "text.mcap"):
        with pytest.raises(api.InputError) as raised:
            api.load_trace(path)
        assert str(path) in str(raised.value) and "\n" not in str(raised.value)


def test_without_pandas_a_table_says_what_to_install(in_memory: api.Run) -> None:
    """pandas is the `api` extra: the summary needs none, a table says so in one line."""
    code = ("import sys; sys.modules['pandas'] = None\n"
            "from orchestrator import api\n"
            "run = api.reference('default', duration=0.02)\n"
            "print(run.summary['steps'])\n"
            "run.tables.states\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 1 and done.stdout == "20\n"
    assert done.stderr.strip().splitlines()[-1] == f"ModuleNotFoundError: {api.PANDAS_MISSING}"


def test_misuse_is_an_input_error_before_anything_runs(fmus: Path) -> None:
    scenario = api.load_scenario("default", duration=0.1)
    with pytest.raises(api.InputError, match="already loaded"):
        api.reference(scenario, seed=2)  # would be silently ignored
    raised: list[BaseException] = []

    def in_a_thread() -> None:
        try:
            api.distributed("default", duration=0.01)
        except BaseException as exc:  # noqa: BLE001 - handed to the test's thread
            raised.append(exc)

    import threading

    thread = threading.Thread(target=in_a_thread)
    thread.start()
    thread.join()
    assert len(raised) == 1 and isinstance(raised[0], api.InputError), raised
    assert "main thread" in str(raised[0])


def test_a_diverged_run_is_a_result_with_the_commands_code(tmp_path: Path, fmus: Path) -> None:
    diverging = {"control.c": 1e7, "simulation.sampling_check": "off"}
    kept = api.reference("default", duration=0.1, overrides=diverging)
    written = api.reference("default", duration=0.1, overrides=diverging, out=tmp_path)
    assert kept.code == written.code == 5 and not kept.ok  # EXIT_DIVERGED, as the command
    assert kept.problem == written.problem == kept.summary["error"]
    assert kept.summary["diverged"]["step"] == 1
    same_but_wall_time(kept.summary, written.summary)
    assert len(kept.tables.states) == len(written.tables.states) == 5  # step 0 only
