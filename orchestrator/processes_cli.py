"""Command-line entries of the run's processes: run, orchestrator, agent, leader, record, router."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

from orchestrator.bus import DEFAULT_ENDPOINT


class Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an exception so that every `finally` runs."""


def exit_cleanly_on_sigterm() -> None:
    def handler(signum: int, _frame: Any) -> None:
        raise Terminated(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)


def _process_arguments(p: argparse.ArgumentParser) -> None:
    from orchestrator.cli import _scenario_arguments

    _scenario_arguments(p)
    p.add_argument("--loss", type=float, default=None, help="Bernoulli loss on every link")
    p.add_argument("--run-id", default=None, help="run id (default: the scenario's name)")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                   help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})")


def _load(args: argparse.Namespace) -> tuple[Any, str]:
    from orchestrator.cli import _run_id, load_scenario

    if args.loss is not None and not 0.0 <= args.loss <= 1.0:
        from orchestrator.cli import UsageError

        raise UsageError(f"--loss {args.loss}: probability outside [0, 1]")
    scenario = load_scenario(args, loss=args.loss)
    return scenario, args.run_id or _run_id(scenario.name)


def cmd_orchestrator(args: argparse.Namespace) -> int:
    from orchestrator.lockstep import Orchestrator

    exit_cleanly_on_sigterm()
    scenario, run_id = _load(args)
    orchestrator = Orchestrator(scenario, run_id, args.endpoint, realtime=args.realtime,
                                recorder=not args.no_recorder)
    code = orchestrator.run()
    if args.stats:
        from orchestrator.lockstep import percentiles_us

        args.stats.write_text(json.dumps({"code": code, "step_time_us": percentiles_us(
            orchestrator.step_times), "realtime": orchestrator._realtime_report()}))
    return code


def cmd_agent(args: argparse.Namespace) -> int:
    from agents.process import AgentProcess
    from orchestrator.cli import UsageError

    exit_cleanly_on_sigterm()
    scenario, run_id = _load(args)
    if args.id not in scenario.followers:
        raise UsageError(f"--id {args.id}: the scenario's followers are 1..{len(scenario.followers)}")
    return AgentProcess(scenario, args.id, run_id, args.endpoint).run()


def cmd_leader(args: argparse.Namespace) -> int:
    from leader.process import run_leader

    exit_cleanly_on_sigterm()
    scenario, run_id = _load(args)
    return run_leader(scenario, run_id, args.endpoint)


def cmd_record(args: argparse.Namespace) -> int:
    from orchestrator.recorder import Recorder

    exit_cleanly_on_sigterm()
    scenario, run_id = _load(args)
    args.out.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(scenario, run_id, args.endpoint, args.out)
    try:
        return recorder.run()
    except KeyboardInterrupt:
        recorder.finish()
        return 143 if isinstance(sys.exc_info()[1], Terminated) else 130


def cmd_router(args: argparse.Namespace) -> int:
    from orchestrator.bus import open_router

    exit_cleanly_on_sigterm()
    session = open_router(args.listen)
    print(f"zenoh router listening on {args.listen}; Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from orchestrator.launcher import launch

    return launch(args)


def add_commands(sub: Any) -> None:
    from orchestrator.cli import _out_arguments

    p = sub.add_parser("run", help="the distributed co-simulation: every node its own process")
    _process_arguments(p)
    _out_arguments(p)
    p.add_argument("--realtime", action="store_true", help="pace steps to the wall clock")
    p.add_argument("--port", type=int, default=None, help="loopback port to listen on (default: free)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("orchestrator", help="the lockstep master (one process of a run)")
    _process_arguments(p)
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--no-recorder", action="store_true", help="(benchmarks) run without a recorder")
    p.add_argument("--stats", type=Path, default=None, help="(benchmarks) write step timings here")
    p.set_defaults(func=cmd_orchestrator)

    p = sub.add_parser("agent", help="one follower's controller (one process of a run)")
    _process_arguments(p)
    p.add_argument("--id", type=int, required=True, help="follower number 1..N")
    p.set_defaults(func=cmd_agent)

    p = sub.add_parser("leader", help="the leader's command generator (one process of a run)")
    _process_arguments(p)
    p.set_defaults(func=cmd_leader)

    p = sub.add_parser("record", help="the recorder (one process of a run)")
    _process_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="folder for trace.mcap")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("router", help="a Zenoh router for runs started by hand")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT)
    p.set_defaults(func=cmd_router)
