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


def _security_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus security (README.md, Several machines)")
    g.add_argument("--tls-ca", type=Path, default=None, metavar="PEM",
                   help="the run's CA certificate; required with a tls/ endpoint")
    g.add_argument("--tls-cert", type=Path, default=None, metavar="PEM",
                   help="this host's certificate, signed by the CA")
    g.add_argument("--tls-key", type=Path, default=None, metavar="PEM", help="its private key")
    g.add_argument("--insecure", action="store_true",
                   help="allow plain tcp/ off loopback (unauthenticated; a trusted network only)")


def _secure_bus(args: argparse.Namespace, endpoint: str, option: str = "--endpoint") -> None:
    """Apply the bus policy to ENDPOINT before anything opens; the TLS identity becomes the default."""
    from orchestrator.bus import use_tls
    from orchestrator.cli import UsageError
    from orchestrator.netsecurity import EndpointRefused, check_endpoint, tls_files

    try:
        tls = tls_files(args.tls_ca, args.tls_cert, args.tls_key)
        check_endpoint(endpoint, tls, insecure=args.insecure, option=option)
    except EndpointRefused as exc:
        raise UsageError(str(exc)) from None
    if args.insecure and tls is None and not _is_local(endpoint):
        print(f"warning: {endpoint}: unauthenticated bus (--insecure)", file=sys.stderr, flush=True)
    use_tls(tls)


def _is_local(endpoint: str) -> bool:
    from orchestrator.netsecurity import is_local

    return is_local(endpoint)


def _bus_failure(command: str, exc: Exception) -> int:
    """A session that could not open (router down, TLS refused): one line, exit code 1."""
    print(f"cosim {command}: {exc}", file=sys.stderr, flush=True)
    return 1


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
    _secure_bus(args, args.endpoint)  # before anything is loaded or opened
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
    _secure_bus(args, args.endpoint)  # before anything is loaded or opened
    scenario, run_id = _load(args)
    if args.id not in scenario.followers:
        raise UsageError(f"--id {args.id}: the scenario's followers are 1..{len(scenario.followers)}")
    return AgentProcess(scenario, args.id, run_id, args.endpoint).run()


def cmd_leader(args: argparse.Namespace) -> int:
    from leader.process import run_leader

    exit_cleanly_on_sigterm()
    _secure_bus(args, args.endpoint)  # before anything is loaded or opened
    scenario, run_id = _load(args)
    return run_leader(scenario, run_id, args.endpoint)


def cmd_record(args: argparse.Namespace) -> int:
    from orchestrator.recorder import Recorder

    exit_cleanly_on_sigterm()
    _secure_bus(args, args.endpoint)  # before anything is loaded or opened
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
    _secure_bus(args, args.listen, option="--listen")
    session = open_router(args.listen)
    how = "mutual TLS" if args.tls_ca else "no authentication"
    print(f"zenoh router listening on {args.listen} ({how}); Ctrl-C to stop", flush=True)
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


def _bus_guarded(func: Any) -> Any:
    """FUNC, with a session that cannot open (router down, TLS refused) reported in one line, exit 1.

    A UsageError is reported here too (one line, exit 2): under `python -m
    orchestrator.cli` the UsageError that main() catches is __main__'s own
    class, not orchestrator.cli.UsageError (tests/test_bad_input.py,
    MODULE_USAGE_ERROR), and these are the commands people start by hand.
    """
    from orchestrator.bus import BusConnectError
    from orchestrator.cli import EXIT_BAD_INPUT, UsageError

    def guarded(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except UsageError as exc:
            print(f"cosim {args.command}: {exc}", file=sys.stderr, flush=True)
            return EXIT_BAD_INPUT
        except BusConnectError as exc:
            return _bus_failure(args.command, exc)

    return guarded


def add_commands(sub: Any) -> None:
    from orchestrator.cli import _out_arguments

    p = sub.add_parser("run", help="the distributed co-simulation: every node its own process")
    _process_arguments(p)
    _out_arguments(p)
    p.add_argument("--realtime", action="store_true", help="pace steps to the wall clock")
    p.add_argument("--live", action="store_true",
                   help="serve the run over the Foxglove WebSocket protocol on localhost")
    p.add_argument("--live-port", type=int, default=8765, help="port of --live (default 8765)")
    p.add_argument("--port", type=int, default=None, help="loopback port to listen on (default: free)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("orchestrator", help="the lockstep master (one process of a run)")
    _process_arguments(p)
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--no-recorder", action="store_true", help="(benchmarks) run without a recorder")
    p.add_argument("--stats", type=Path, default=None, help="(benchmarks) write step timings here")
    _security_arguments(p)
    p.set_defaults(func=_bus_guarded(cmd_orchestrator))

    p = sub.add_parser("agent", help="one follower's controller (one process of a run)")
    _process_arguments(p)
    p.add_argument("--id", type=int, required=True, help="follower number 1..N")
    _security_arguments(p)
    p.set_defaults(func=_bus_guarded(cmd_agent))

    p = sub.add_parser("leader", help="the leader's command generator (one process of a run)")
    _process_arguments(p)
    _security_arguments(p)
    p.set_defaults(func=_bus_guarded(cmd_leader))

    p = sub.add_parser("record", help="the recorder (one process of a run)")
    _process_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="folder for trace.mcap")
    _security_arguments(p)
    p.set_defaults(func=_bus_guarded(cmd_record))

    p = sub.add_parser("router", help="a Zenoh router for runs started by hand")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT)
    _security_arguments(p)
    p.set_defaults(func=_bus_guarded(cmd_router))
