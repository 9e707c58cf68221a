"""`cosim reference` and `cosim validate`: the commands that run user code in one process.

Both run under `orchestrator.run.supervision`: the work in a forked child, this process
watching the deadline of each call of user code. When the child hangs or dies, what it could
not finish is finished here: the trace (what reached the disk, with an `end` record saying how
the run ended), summary.json, the lock; and one line names the call.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import traceback
from pathlib import Path
from typing import Any

from agents import usercode
from agents.node import ControllerFault
from orchestrator.api import reference_summary
from orchestrator.cli.common import LOCK_FILE, claim_out, load_scenario, run_id_of
from orchestrator.cli.report import print_error, print_summary
from orchestrator.errors import EXIT_DIVERGED, EXIT_FAILED, TRACE_FILE
from orchestrator.run.summary import write_summary
from orchestrator.run.supervision import UserCodeFailed, run_supervised, user_code_log

LOG = Path("logs") / "reference.log"  # in the output folder: tracebacks and stacks of user code


def cmd_reference(args: argparse.Namespace) -> int:
    return run_supervised(lambda: _reference(args), on_failure=_after_the_child)


def cmd_validate_controllers(scenario: Any) -> None:
    """Build (and close) every follower's controller: an __init__ that raises, hangs or crashes
    is found here, not at the run's step 0."""
    from orchestrator.run.reference import build_nodes

    usercode.set_deadline(scenario.simulation.step_deadline)
    usercode.set_info(protocol=scenario.control.protocol, h=scenario.h)
    for node in build_nodes(scenario).values():
        node.close()


def _reference(args: argparse.Namespace) -> int:
    from agents.divergence import outcome_of
    from orchestrator.run.reference import run_reference
    from orchestrator.trace.metadata import gains_report

    scenario = load_scenario(args, loss=args.loss, check_period=True)
    with claim_out(args.out, scenario.name, args.force) as out, user_code_log(out / LOG) as log:
        usercode.set_info(out=str(out), scenario=scenario.name, window=scenario.simulation.metrics_window)
        logged: list[BaseException] = []

        def keep(exc: BaseException) -> None:  # a failure of user code: its traceback, in the log
            logged.append(exc)
            log.write("".join(traceback.format_exception(exc)))
            log.flush()

        try:
            result = run_reference(scenario, out, run_id_of(scenario.name), log=keep)
        except ControllerFault as exc:  # an __init__ that raised: nothing ran, no trace
            keep(exc)
            result = {"wall_time_s": 0.0, "error": str(exc), "error_step": None, "diverged": None,
                      "interrupt": None}
        except OSError as exc:  # a write to the open trace carries no name: give it
            raise OSError(exc.errno, exc.strerror, exc.filename or str(out / TRACE_FILE)) from None
        error = result["error"]
        if error and logged:
            error = f"{error} (traceback in {out / LOG})"
        metrics = _metrics(out, scenario.simulation.metrics_window)
        summary = reference_summary(scenario, metrics, {**result, "error": error}, gains_report,
                                    outcome_of)
        summary_path = write_summary(out, summary)
    if metrics:
        print_summary(summary)
    print(f"trace: {out / TRACE_FILE}\nsummary: {summary_path}")
    if error:
        print_error("reference", error)
    if result["interrupt"] is not None:
        raise result["interrupt"]
    if error:
        return EXIT_DIVERGED if result["diverged"] else EXIT_FAILED
    return 0


def _metrics(out: Path, window: float | None) -> dict[str, Any]:
    from orchestrator.trace.metrics import trace_metrics

    if not (out / TRACE_FILE).is_file():
        return {}
    metrics, _ = trace_metrics(out / TRACE_FILE, window_s=window)
    return metrics


def _after_the_child(failure: UserCodeFailed) -> None:
    """The child hung or died: finish what it left (trace, summary, lock), say the line if
    it was an interrupt (else the command line says it)."""
    from agents.divergence import outcome_of
    from orchestrator.run.reference import end_record
    from orchestrator.trace.writer import adopt_partial

    info = usercode.read_info()
    if "out" not in info:
        return  # it ended before it had an output folder: nothing to finish
    out, line = Path(info["out"]), str(failure)
    trace = out / TRACE_FILE
    adopt_partial(trace)  # the child's writer never ended: its file, under the partial name
    step = failure.call.step if failure.call is not None else None
    if trace.is_file() and not info.get("trace_finished"):  # its watchdog did not finish it
        _finish_trace(trace, end_record(max(step or 0, 0), line, None))
    summary = {"mode": "reference", "scenario": info.get("scenario"), "error": line,
               "outcome": outcome_of(line), "diverged": None, "wall_time_s": failure.elapsed_s}
    try:
        summary = {**summary, **_metrics(out, info.get("window"))}
    except Exception:  # noqa: BLE001 - a trace the child cut where nothing is readable
        pass
    path = write_summary(out, summary)
    _remove_lock(out)
    if "completion" in summary:
        print_summary(summary)
    print(f"trace: {trace}\nsummary: {path}")
    if failure.interrupted:
        print_error("reference", line)


def _finish_trace(trace: Path, end: dict[str, Any]) -> None:
    """The trace the child was writing, cut where it died, rewritten whole with its `end`."""
    from orchestrator.trace.rewrite import rewrite

    try:
        rewrite(trace, trace, extra_metadata=lambda _n: {"end": {"json": json.dumps(end, sort_keys=True)}})
    except Exception:  # noqa: BLE001 - nothing readable (cut before its first chunk): left for repair
        pass


def _remove_lock(out: Path) -> None:
    """The lock file of a child that was killed (the kernel dropped its lock, not its file)."""
    path = out / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        path.unlink(missing_ok=True)
    except OSError:
        pass  # another run holds it now: its file
    finally:
        os.close(fd)

