"""The `cosim` command line. Every bad input ends in one line and exit code 2."""

from __future__ import annotations

import argparse
import atexit
import os
import signal
import sys
from pathlib import Path
from typing import Any, NoReturn

from agents.graph import GraphError
from agents.node import ControllerFault
from orchestrator.cli import conformance, fmu, processes, sweep, traces
from orchestrator.cli.common import (
    load_scenario,
    loss_argument,
    make_folder,
    out_arguments,
    scenario_arguments,
)
from orchestrator.cli.reference import cmd_reference, cmd_validate_controllers
from orchestrator.cli.report import plural, print_error
from orchestrator.errors import (
    EXIT_BAD_INPUT,
    EXIT_BROKEN_PIPE,
    EXIT_DAMAGED,
    EXIT_FAILED,
    EXIT_WRITE_FAILED,
    DamagedSelection,
    UsageError,
    exit_cleanly_on_sigterm,
    interrupted_exit_code,
    is_disk_full,
    write_failure,
)
from orchestrator.run import lineage
from orchestrator.run.supervision import UserCodeFailed, run_supervised
from plant_fmu.errors import FMUError


def cmd_build_fmu(args: argparse.Namespace) -> int:
    from plant_fmu.build import CHECKOUT_FMUS, BuildError, build_all

    out = CHECKOUT_FMUS if args.out is None else make_folder(args.out.absolute())
    try:
        paths = build_all(out, force=args.force, external=not args.own)
    except BuildError as exc:
        print_error("build-fmu", str(exc))
        return 1
    for path in paths:
        print(path.absolute())  # the same file from any folder a user runs this in
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    # under the user-code deadline: the import, the FMUs' checks, the sampling check's steps and
    # every controller's __init__ run in a supervised child (orchestrator/run/supervision.py)
    return run_supervised(lambda: _validate(args))


def _validate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args, loss=args.loss, check_period=not args.print_resolved)
    if not args.print_resolved:
        cmd_validate_controllers(scenario)
    if args.print_resolved:
        import tomli_w

        print(tomli_w.dumps(scenario.document), end="")
        return 0
    from orchestrator.scenario.sampling import MODELLED_PROTOCOLS

    lam, c = scenario.gains()
    # λ and c are the law (28)'s: a plug-in or an FMU controller has its own, or none
    law = (f", lambda = {lam:g}, c = {c:g}" if scenario.control.protocol in MODELLED_PROTOCOLS
           else f", control.protocol = {scenario.control.protocol}")
    print(f"{scenario.source}: ok ({scenario.graph.followers} followers, "
          f"{len(scenario.graph.edges)} edges, {scenario.steps} {plural(scenario.steps, 'step')} "
          f"of {scenario.h:g} s{law}"
          + (f", adaptation_gain = {scenario.control.adaptation_gain:g}, chosen for h"
             if scenario.control.gains == "sampled" else "") + ")")
    report = args.sampling_report
    if report is not None:
        print(report.line())
    else:
        from orchestrator.scenario.sampling import unchecked_reason

        print(f"sampled loop: not checked ({unchecked_reason(scenario)})")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from orchestrator.bench.measure import main as bench_main

    return bench_main(quick=args.quick, as_json=args.json, write_docs=args.write_docs, levers=args.levers)


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cosim")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


class _Parser(argparse.ArgumentParser):
    """argparse with a bad option reported in one line, like every other bad input
    (argparse's own error prints the whole usage first; here it is one --help away)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message} (see {self.prog} --help)\n")

    def parse_args(self, args: Any = None, namespace: Any = None) -> argparse.Namespace:  # type: ignore[override]
        """As argparse's, but an argument the subcommand does not take is named with that
        subcommand and its --help (argparse names the top level: "cosim: unrecognized ...")."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            words = [self.prog, getattr(parsed, "command", None), getattr(parsed, "fmu_command", None)]
            command = " ".join(word for word in words if word)
            elsewhere = _commands_with(self, [e.split("=", 1)[0] for e in extras if e.startswith("-")],
                                       getattr(parsed, "command", None))
            self.exit(EXIT_BAD_INPUT, f"{command}: unrecognized arguments: {' '.join(extras)} "
                      f"(see {command} --help{elsewhere})\n")
        return parsed


def _commands_with(parser: argparse.ArgumentParser, options: list[str], command: str | None) -> str:
    """", OPTION is an option of cosim run, ..." for the options other subcommands take."""
    subcommands = next((a.choices for a in parser._actions  # argparse keeps them here only
                        if isinstance(a, argparse._SubParsersAction)), {})
    said = []
    for option in options:
        owners = [name for name, sub in subcommands.items()
                  if name != command and option in sub._option_string_actions]
        if owners:
            said.append(f"{option} is an option of {', '.join(f'cosim {o}' for o in owners[:4])}")
    return "; " + "; ".join(said) if said else ""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cosim", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                        help="print the version of cosim and exit")
    sub = parser.add_subparsers(dest="command", required=True,  # sub-parsers are _Parser too
                                help="what to do; `cosim COMMAND --help` for its options")

    p = sub.add_parser("build-fmu", help="build the plant FMUs (FMI 2.0 and 3.0) and print their "
                       "absolute paths")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="build into DIR/fmi2, DIR/fmi3, ... (default: the checkout's build/fmus, where "
                        "the shipped scenarios look, from whatever folder this runs in)")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument("--own", action="store_true",
                   help="only the project's own C plants, not those of plant_fmu/external, whose "
                        "generators (pythonfmu) are test extras")
    p.set_defaults(func=cmd_build_fmu)

    p = sub.add_parser("reference", help="run the whole network in one process (the oracle, "
                       "lossless or lossy)")
    scenario_arguments(p)
    loss_argument(p)
    out_arguments(p)
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("validate", help="check a scenario and its FMUs without running it")
    scenario_arguments(p)
    loss_argument(p)
    p.add_argument("--print", action="store_true", dest="print_resolved",
                   help="print the fully resolved scenario (after extends, --set and flags) as TOML")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="the lockstep's speed against the bus's own ceiling, real time, levers")
    p.add_argument("--quick", action="store_true", help="short runs, one round (about ten minutes here)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    p.add_argument("--write-docs", action="store_true",
                   help="replace the Lockstep section of docs/BENCHMARKS.md (a full bench only)")
    p.add_argument("--levers", action="store_true",
                   help="also measure each data-plane lever against its alternative, interleaved")
    p.set_defaults(func=cmd_bench)

    traces.add_commands(sub)
    processes.add_commands(sub)
    fmu.add_commands(sub)
    conformance.add_commands(sub)
    sweep.add_commands(sub)
    return parser


# the commands whose user code (plug-ins, FMUs) runs in this process or its children: what that
# code forks or spawns and leaves is ended with the command (orchestrator/run/lineage.py)
ENDS_ITS_DESCENDANTS = ("run", "reference", "sweep")


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    ends_descendants = argv is None and args.command in ENDS_ITS_DESCENDANTS
    if ends_descendants:
        lineage.adopt_orphans()
    if argv is None and args.command == "reference":
        # Ctrl-C and SIGTERM taken as `cosim run` and `cosim sweep` take them, whatever this
        # process inherited: started with SIGINT ignored (a shell script's background job, a
        # test runner's worker) it ignored Ctrl-C, and its supervised child with it
        exit_cleanly_on_sigterm()
    try:
        return int(args.func(args) or 0)
    except (UsageError, GraphError, FMUError) as exc:  # ScenarioError is a UsageError
        print_error(args.command, str(exc))
        return EXIT_BAD_INPUT
    except DamagedSelection as exc:
        print_error(args.command, str(exc))
        return EXIT_DAMAGED
    except (UserCodeFailed, ControllerFault) as exc:  # a plug-in or FMU hung, crashed or raised
        print_error(args.command, str(exc))
        return EXIT_FAILED
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM (errors.Terminated)
        return interrupted_exit_code(interrupt)
    except OSError as exc:
        if not is_disk_full(exc):
            raise  # anything else is a fault of ours: its traceback is the report
        print_error(args.command, write_failure(exc))
        return EXIT_WRITE_FAILED
    finally:
        _close_sessions()
        if ends_descendants:
            lineage.end_descendants()


def _close_sessions() -> None:
    """Close what a command left open of its Zenoh sessions, whatever it ended on (an
    uncaught exception included): else the process waits for zenoh's threads for ever at exit.
    Looked up, not imported: commands that never touch the bus do not load Zenoh for this."""
    session = sys.modules.get("orchestrator.bus.session")
    if session is not None:
        session.close_all_sessions()


def main(argv: list[str] | None = None) -> int:
    """`cosim ARGS`; stdout closed early (`cosim inspect T | head`) ends it quietly."""
    try:
        try:
            code = _run(argv)
        finally:  # also after --help's SystemExit: a closed pipe shows here, not at exit
            sys.stdout.flush()
    except BrokenPipeError:
        # The standard remedy (Python docs, "Note on SIGPIPE"): point stdout at devnull so
        # that the interpreter's own flush at exit does not fail again, and stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt as interrupt:
        # a second Ctrl-C (or SIGTERM) that lands after the command's own clean-up, while its
        # sessions close: the exit it was going to make, not a traceback
        return interrupted_exit_code(interrupt)
    finally:
        if argv is None:  # this process is the command: what is left is its exit
            _ignore_signals_from_now_on()
    if argv is None and "pyarrow" in sys.modules:
        _exit_past_pyarrow(code)
    return code


def _exit_past_pyarrow(code: int) -> None:
    """End a command that loaded pyarrow with its own code: pyarrow's C++ side sometimes aborts
    a process at exit, after the command is done ("terminate called without an active
    exception", SIGABRT instead of `cosim plot-sweep`'s exit 2 once in a CI run of stop 39).
    Python's exit handlers run as at a normal exit; the C++ static destructors do not."""
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _ignore_signals_from_now_on() -> None:
    """The interpreter's shutdown puts SIGINT back to its default, so a second Ctrl-C that came
    after a fast clean-up killed `cosim run` by the signal (-2) instead of letting it exit 130."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
