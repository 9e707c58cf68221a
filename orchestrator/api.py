"""The Python API: what `cosim reference`, `cosim run` and `cosim export` do, as functions.

For a notebook or an optimiser's loop (docs/VIEWING.md, "From Python")::

    from orchestrator import api

    run = api.reference("default", duration=2, overrides={"control.c": 200})
    run.summary["last_5s"]["max_abs_q_error"]
    run.tables.states            # pandas DataFrame: t, node, step, q, qd

- `reference` runs the whole network in this process, as `cosim reference`
  does: no subprocess. Without ``out`` it writes no trace (its messages go
  straight into the metrics and the tables, as a sweep's points do).
- `distributed` is `cosim run`: this process hosts the router and the recorder
  and starts the run's processes, as the command does. Call it from the main
  thread (a run takes SIGINT and SIGTERM for its duration, then gives them back).
- `load_trace` reads any trace into the same tables.

The options mean what the command line's do: ``overrides`` is ``--set`` (a
list of "key=value" texts, or a mapping whose values are either such texts or
Python values written as TOML), ``duration``, ``seed``, ``loss`` and
``metrics_window`` are ``--duration``, ``--seed``, ``--loss`` and
``--metrics-window``. Bad input of any kind raises `InputError`, whose message is
the line the command prints (exit code 2 there). A run that diverges or fails is
a result, not an exception: its ``summary["error"]`` and ``code`` say how it ended.

The tables are pandas DataFrames, with the columns of `cosim export`'s tables
(`orchestrator.trace.export`); pandas is the `cosim[api]` extra, imported only
when a table is asked for, so that an optimiser that reads only the summary
does not need it.
"""

from __future__ import annotations

import os
import re
import tempfile
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.bus.certs import resolve_mesh
from orchestrator.errors import EXIT_DIVERGED, EXIT_FAILED, TRACE_FILE, UsageError
from orchestrator.scenario import Scenario
from orchestrator.trace.export import read_into
from orchestrator.trace.frames import PANDAS_MISSING as PANDAS_MISSING  # part of this API too
from orchestrator.trace.frames import Tables, memory_tables

Overrides = Sequence[str] | Mapping[str, Any]


class InputError(UsageError):
    """Bad input to the API (a scenario, an override, an option, a trace that is none): the
    message is the one line the command line prints for it, where it exits with code 2."""


@contextmanager
def bad_input() -> Iterator[None]:
    """Every kind of bad input the layers below raise, as one `InputError` with its message."""
    from agents.graph import GraphError
    from plant_fmu.errors import FMUError

    try:
        yield
    except InputError:
        raise
    except (UsageError, GraphError, FMUError) as exc:  # ScenarioError is a UsageError
        raise InputError(str(exc)) from None


def override_texts(overrides: Overrides | None) -> list[str]:
    """``--set`` texts of a list of them or of a mapping (a value that is not a text is written
    as TOML, so that 200, 0.5, True and [1, 2] mean what they mean in a scenario file)."""
    if overrides is None:
        return []
    if isinstance(overrides, str):
        return [overrides]
    if not isinstance(overrides, Mapping):
        return [str(text) for text in overrides]
    import tomli_w

    texts = []
    for key, value in overrides.items():
        if not isinstance(value, str):
            try:
                value = tomli_w.dumps({"v": value}).split("=", 1)[1].strip()
            except TypeError as exc:
                raise InputError(f"--set {key}: {value!r} is no TOML value ({exc})") from None
        texts.append(f"{key}={value}")
    return texts


def load_scenario(scenario: str | Path | None = "default", *, overrides: Overrides | None = None,
                  duration: float | None = None, seed: int | None = None, loss: float | None = None,
                  metrics_window: float | None = None, check_period: bool = True) -> Scenario:
    """A scenario resolved and checked with its FMUs, as every command loads it; with
    ``check_period`` (as `cosim run`, `reference` and `validate` do) also the sampling-period
    check, simulation.sampling_check (docs/PROTOCOL.md §7)."""
    from orchestrator.scenario import load
    from orchestrator.scenario.plants import check_plants

    with bad_input():
        if loss is not None and not 0.0 <= loss <= 1.0:
            raise UsageError(f"--loss {loss}: probability outside [0, 1]")
        resolved = load(None if scenario is None else str(scenario), override_texts(overrides),
                        duration, seed, loss, metrics_window)
        check_plants(resolved)
        if check_period:
            from orchestrator.scenario.sampling import check_sampling

            check_sampling(resolved)
    return resolved


def load_trace(trace: str | Path) -> Tables:
    """Every message of a trace (a run folder or its trace.mcap) in the tables of `Tables`."""
    path = Path(trace)
    if path.is_dir():
        path = path / TRACE_FILE
    from orchestrator.cli.traces import check_trace

    with bad_input():
        check_trace(path)  # a regular MCAP file: a FIFO or /dev/zero is refused in one line
        kinds = memory_tables()
        contents, _left_out = read_into(path, kinds)
        if contents.messages == 0:
            reason = contents.error or contents.damage_note()
            raise UsageError(f"{path}: the trace holds no messages" + (f" ({reason})" if reason else ""))
    return Tables(kinds)


@dataclass
class Run:
    """How a run ended: its summary (summary.json's content), the exit code the command would
    end with, its trace (None if none was written) and its tables."""

    summary: dict[str, Any]
    code: int
    trace: Path | None
    problem: str | None = None  # what the command prints as its error line, if anything
    warnings: list[str] = field(default_factory=list)
    summary_path: Path | None = None
    _tables: Tables | None = None

    @property
    def ok(self) -> bool:
        return self.code == 0

    @property
    def tables(self) -> Tables:
        """The run's tables: from its messages as they were made, or read from its trace."""
        if self._tables is None:
            if self.trace is None:
                raise InputError("this run wrote no trace and kept no tables")
            self._tables = load_trace(self.trace)
        return self._tables


def reference(scenario: str | Path | Scenario | None = "default", *, overrides: Overrides | None = None,
              duration: float | None = None, seed: int | None = None, loss: float | None = None,
              metrics_window: float | None = None, out: str | Path | None = None,
              force: bool = False) -> Run:
    """`cosim reference`, in this process: the whole network without a bus. With ``out``, its
    trace.mcap and summary.json go there (refused if it holds a trace, unless ``force``);
    without, nothing is written and the tables are kept in memory."""
    from agents.divergence import outcome_of
    from orchestrator.run.reference import run_reference, trace_records
    from orchestrator.trace.metadata import gains_report
    from orchestrator.trace.metrics import SyncMetrics, trace_metrics

    given = (overrides, duration, seed, loss, metrics_window)
    if isinstance(scenario, Scenario) and any(option is not None for option in given):
        raise InputError("a scenario already loaded takes no overrides, duration, seed, loss or "
                         "metrics_window: give them to load_scenario, or give the scenario's name")
    resolved = scenario if isinstance(scenario, Scenario) else load_scenario(
        scenario, overrides=overrides, duration=duration, seed=seed, loss=loss,
        metrics_window=metrics_window)
    window = resolved.simulation.metrics_window
    if out is None:
        metrics, kinds = SyncMetrics(window_s=window), memory_tables()

        def tap(topic: str, message: dict[str, Any]) -> None:
            metrics.add(topic, message)
            kinds.add(topic, message)

        result = run_reference(resolved, None, run_id_of(resolved.name), tap=tap)
        if result.get("interrupt") is not None:  # Ctrl-C or SIGTERM: the caller's to handle
            raise result["interrupt"]
        held = trace_records(resolved, result)  # what its trace would say: the metrics are the trace's
        summary = reference_summary(resolved, metrics.result(held), result, gains_report, outcome_of)
        return Run(summary, _reference_code(result), None, result["error"], _tables=Tables(kinds))
    from orchestrator.cli.common import claim_out
    from orchestrator.run.summary import write_summary

    with bad_input(), claim_out(Path(out), resolved.name, force) as folder:
        try:
            result = run_reference(resolved, folder, run_id_of(resolved.name))
        except OSError as exc:  # a write to the open trace carries no name: give it
            raise OSError(exc.errno, exc.strerror, exc.filename or str(folder / TRACE_FILE)) from None
        metrics_of_trace, _ = trace_metrics(folder / TRACE_FILE, window_s=window)
        summary = reference_summary(resolved, metrics_of_trace, result, gains_report, outcome_of)
        summary_path = write_summary(folder, summary)
    if result.get("interrupt") is not None:  # the trace and summary say so; the caller handles it
        raise result["interrupt"]
    return Run(summary, _reference_code(result), folder / TRACE_FILE, result["error"],
               summary_path=summary_path)


def reference_summary(scenario: Scenario, metrics: dict[str, Any], result: dict[str, Any],
                       gains_report: Any, outcome_of: Any) -> dict[str, Any]:
    return {"mode": "reference", "scenario": scenario.name, **metrics,
            "wall_time_s": result["wall_time_s"], "gains": gains_report(scenario),
            "error": result["error"], "outcome": outcome_of(result["error"]),
            "diverged": result["diverged"]}


def _reference_code(result: dict[str, Any]) -> int:
    if not result["error"]:
        return 0
    return EXIT_DIVERGED if result["diverged"] else EXIT_FAILED


def run_id_of(name: str) -> str:
    from orchestrator.cli.common import run_id_of as safe

    return safe(name)


def distributed(scenario: str | Path | None = "default", *, overrides: Overrides | None = None,
                duration: float | None = None, seed: int | None = None, loss: float | None = None,
                metrics_window: float | None = None, out: str | Path | None = None,
                force: bool = False, run_id: str | None = None, mesh: bool | None = None,
                realtime: bool = False, realtime_policy: str | None = None, sched: str | None = None,
                live_port: int | None = None, port: int | None = None,
                passwords: dict[str, str] | None = None) -> Run:
    """`cosim run`: every node its own process, this process the router and the recorder.

    Its trace and summary go to ``out`` (default: a temporary folder, removed once the
    tables are read). The other options are `cosim run`'s: ``run_id`` (--run-id), ``mesh``
    (None: the peer mesh with ``realtime``, else the router; `resolve_mesh`),
    ``realtime`` and ``realtime_policy``, ``sched`` (off, fifo, pin or fifo,pin), ``live_port``
    (--live on that port), ``port`` (loopback TCP instead of a private Unix socket) and
    ``passwords`` (--users: participant -> password; default fresh ones)."""
    from orchestrator.run.pacing import POLICIES

    if threading.current_thread() is not threading.main_thread():
        raise InputError("api.distributed: call it from the main thread (a run takes SIGINT and "
                         "SIGTERM for its duration, and only the main thread can)")
    with bad_input():
        if realtime_policy is not None and not realtime:
            raise UsageError(f"--realtime-policy {realtime_policy}: only with --realtime (a run "
                             "that is not paced is never late)")
        if realtime_policy is not None and realtime_policy not in POLICIES:
            raise UsageError(f"--realtime-policy {realtime_policy}: one of {', '.join(POLICIES)}")
        if sched is not None and sched not in ("off", "fifo", "pin", "fifo,pin"):
            raise UsageError(f"--sched {sched}: one of off, fifo, pin, fifo,pin")
        if run_id is not None and not re.fullmatch(r"[A-Za-z0-9_-]+", run_id):
            raise UsageError(f"{run_id!r} is not a run id: letters, digits, '_' and '-' only (it "
                             "becomes one chunk of the bus's key cosim/<run>/...)")
    # handed to every child as --sched, and to the router's threads by the launcher
    sched = None if sched in (None, "off") else sched
    if out is not None:
        return launch_run(scenario, override_texts(overrides), duration, seed, loss,
                          metrics_window, Path(out), force, run_id, mesh, realtime,
                          realtime_policy or "warn", live_port, port, passwords, sched=sched)
    with tempfile.TemporaryDirectory(prefix="cosim-run-") as folder:
        run = launch_run(scenario, override_texts(overrides), duration, seed, loss,
                         metrics_window, Path(folder), True, run_id, mesh, realtime,
                         realtime_policy or "warn", live_port, port, passwords, sched=sched)
        if run.trace is not None and run.trace.exists():
            run._tables = load_trace(run.trace)
        run.trace = run.summary_path = None  # gone with the folder
        return run


def child_arguments(scenario: Scenario, run_id: str, endpoint: str, overrides: list[str],
                    duration: float | None, seed: int | None, loss: float | None,
                    metrics_window: float | None, mesh: bool, sched: str | None = None) -> list[str]:
    """The arguments every child of a run gets, so that each loads the same scenario; each is
    told the launcher's pid (it dies with it, and names it) and the scheduling it is to ask
    for (--sched, never read from the environment)."""
    common = [scenario.source, "--run-id", run_id, "--endpoint", endpoint]
    for override in overrides:
        common += ["--set", override]
    if duration is not None:
        common += ["--duration", repr(float(duration))]
    if seed is not None:
        common += ["--seed", str(seed)]
    if loss is not None:
        common += ["--loss", repr(float(loss))]
    if metrics_window is not None:
        common += ["--metrics-window", repr(float(metrics_window))]
    if scenario.control.gains == "sampled":  # chosen once, here: a child searching again costs
        # minutes on a large network, and each of them would
        control = scenario.control
        common += ["--sampled-gains", f"{control.c!r},{control.lam!r},{control.adaptation_gain!r}"]
    if mesh:
        common.append("--mesh")
    if sched is not None:
        common += ["--sched", sched]
    return common + ["--launcher-pid", str(os.getpid())]


def launch_run(scenario: str | Path | None, overrides: list[str], duration: float | None,
               seed: int | None, loss: float | None, metrics_window: float | None, out: Path | None,
               force: bool, run_id: str | None, mesh: bool | None, realtime: bool, policy: str,
               live_port: int | None, port: int | None, passwords: dict[str, str] | None,
               ros2: str | None = None, ros2_domain: int = 0, sched: str | None = None,
               check_period: bool = True, external: tuple[str, ...] = ()) -> Run:
    """`distributed` and `cosim run`: the checks of the input, then the run (``out`` None:
    the command's default folder, runs/<name>)."""
    from orchestrator.bus.access import new_passwords, participant_names
    from orchestrator.bus.session import (
        free_loopback_port,
        port_in_use,
        private_socket_folder,
        unix_socket_endpoint,
    )
    from orchestrator.cli.common import claim_out
    from orchestrator.run.launcher import RunRequest, launch

    with bad_input():  # every check of the input, before any process
        # --external plant-N: that plant is a device's (docs/WIRE.md §8), for every process
        overrides = [*overrides, *(f"plants.{name.removeprefix('plant-')}.device=true"
                                   for name in external if re.fullmatch(r"plant-[1-9][0-9]*", name))]
        # check_period False: the caller ran the sampling check already (cosim run: in a
        # supervised child, as user code under its deadline)
        resolved = load_scenario(scenario, overrides=overrides, duration=duration, seed=seed,
                                 loss=loss, metrics_window=metrics_window, check_period=check_period)
        run_id = run_id or run_id_of(resolved.name)
        if port is not None and port_in_use("127.0.0.1", port):
            raise UsageError(f"--port {port}: port already in use on 127.0.0.1")
        # the live view's listener sets SO_REUSEADDR (orchestrator/run/live_relay.py), so a port
        # in TIME_WAIT after an earlier run is free for it
        if live_port is not None and port_in_use("127.0.0.1", live_port, reuse_address=True):
            raise UsageError(f"--live-port {live_port}: port already in use on 127.0.0.1")
        names = participant_names(resolved.followers, resolved.devices)
        for name in external:  # the roles a participant written elsewhere may take (docs/WIRE.md)
            if name not in names or name in ("orchestrator", "recorder"):
                n = len(resolved.followers)
                raise UsageError(f"--external {name}: not a role of this run; one of leader, "
                                 f"agent-1..agent-{n}, plant-1..plant-{n} (a device)")
        mesh, fallback = resolve_mesh(mesh, realtime)
        passwords = passwords or new_passwords(names)
        if missing := [n for n in names if n not in passwords]:
            raise UsageError(f"--users: no password for {', '.join(missing)}")
    with ExitStack() as stack:
        with bad_input():
            folder = stack.enter_context(claim_out(out, resolved.name, force))
        sockets = stack.enter_context(private_socket_folder())
        # a Unix socket in a folder only this user can enter, unless TCP was asked for: another
        # user of the machine cannot reach it (docs/MULTIHOST.md, "Other users of the machine")
        endpoint = (f"tcp/127.0.0.1:{port}" if port is not None
                    else unix_socket_endpoint(sockets, "router"))
        # the mesh's peers link to the router by mutual TLS as to each other (docs/MULTIHOST.md,
        # "The peer mesh"); participants that join by themselves, at `endpoint`
        peers_endpoint = f"tls/127.0.0.1:{free_loopback_port()}" if mesh else None
        arguments = child_arguments(resolved, run_id, peers_endpoint or endpoint, overrides, duration,
                                    seed, loss, metrics_window, mesh, sched)
        outcome = launch(RunRequest(resolved, run_id, folder, endpoint, arguments, passwords,
                                    realtime=realtime, realtime_policy=policy,
                                    live_port=live_port, mesh=mesh, peers_endpoint=peers_endpoint,
                                    sockets=sockets, ros2=ros2,
                                    ros2_domain=ros2_domain, sched=sched,
                                    external=tuple(dict.fromkeys(external))))
    return Run(outcome.summary or {}, outcome.code,
               outcome.trace if outcome.trace.exists() else None, outcome.problem,
               [*([fallback] if fallback else []), *outcome.warnings], outcome.summary_path)
