"""What every process of a run does before its own work: the peer mesh, the bus policy and the
login, then the scenario; and a session that cannot open reported in one line."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from orchestrator.cli.common import load_scenario, run_id_of
from orchestrator.cli.report import print_error
from orchestrator.errors import EXIT_FAILED, UsageError, exit_cleanly_on_sigterm
from orchestrator.scenario import Scenario


def log_in(args: argparse.Namespace, name: str) -> None:
    """This process's login, if it was given a password: its participant name is its user name."""
    from orchestrator.bus.access import MAX_CREDENTIALS_BYTES, CredentialsError, parse_users, read_password
    from orchestrator.bus.session import use_credentials

    if args.password_file is None:
        return
    users = None
    if str(args.password_file) == "-":
        # bounded like a password file: stdin may be /dev/zero or a pipe that never ends
        password = sys.stdin.readline(MAX_CREDENTIALS_BYTES).strip()
        if not password:
            raise UsageError("--password-file -: no password on stdin")
        if not password.isprintable() or len(password) >= MAX_CREDENTIALS_BYTES - 1:
            raise UsageError("--password-file -: what stdin holds is not one line of a password")
        if args.mesh:  # Zenoh checks a dialling peer's password: cosim run hands over the other peers' too
            text = sys.stdin.read(MAX_CREDENTIALS_BYTES + 1)
            if len(text) > MAX_CREDENTIALS_BYTES:
                raise UsageError(f"--mesh --password-file -: more than {MAX_CREDENTIALS_BYTES} bytes of "
                                 "users on stdin")
            try:
                users = parse_users(text, "--mesh --password-file -: the users after it")
            except CredentialsError as exc:
                raise UsageError(str(exc)) from None
    elif args.mesh:
        raise UsageError("--mesh with --password-file FILE: a peer of the mesh needs the other "
                         "peers' passwords too; cosim run --mesh hands them over on stdin")
    else:
        try:
            password = read_password(args.password_file)
        except CredentialsError as exc:
            raise UsageError(f"--password-file: {exc}") from None
    use_credentials(name, password, users)


def secure_bus(args: argparse.Namespace, endpoint: str, option: str = "--endpoint") -> None:
    """Apply the bus policy to ENDPOINT before anything opens; the TLS identity becomes the default."""
    from orchestrator.bus.policy import EndpointRefused, check_endpoint, is_local, tls_files
    from orchestrator.bus.session import use_tls

    try:
        tls = tls_files(args.tls_ca, args.tls_cert, args.tls_key)
        check_endpoint(endpoint, tls, insecure=args.insecure, option=option, mesh=is_mesh_peer(args))
    except EndpointRefused as exc:
        raise UsageError(str(exc)) from None
    if args.insecure and tls is None and not is_local(endpoint):
        print(f"warning: {endpoint}: unauthenticated bus (--insecure)", file=sys.stderr, flush=True)
    use_tls(tls)


def is_mesh_peer(args: argparse.Namespace) -> bool:
    """Whether this process is a peer of the mesh (a run's process given --mesh-listen; the
    router, `cosim router --mesh`, is none)."""
    return getattr(args, "mesh_listen", None) is not None


def use_mesh(args: argparse.Namespace, endpoint: str) -> None:
    from orchestrator.bus.policy import is_local, scheme_and_host
    from orchestrator.bus.session import use_mesh

    if not args.mesh:
        return
    listen = getattr(args, "mesh_listen", None)
    for where in [endpoint, *([listen] if listen else []), *getattr(args, "mesh_peer", [])]:
        if not is_local(where):
            raise UsageError(f"--mesh: {where} is neither a Unix socket nor on loopback; the peer "
                             "mesh is for one machine only")
    if not hasattr(args, "mesh_listen"):
        return  # the router (cosim router --mesh): it only stops brokering between peers
    if listen is None:
        raise UsageError("--mesh: give this process --mesh-listen ENDPOINT, and --mesh-peer for each "
                         "process started before it (cosim run --mesh does it)")
    if not all(scheme_and_host(where)[0] == "tls" for where in [listen, *args.mesh_peer]):
        raise UsageError("--mesh: the peers' links are mutual TLS: tls/127.0.0.1:PORT for --mesh-listen "
                         "and every --mesh-peer")
    if None in (args.tls_ca, args.tls_cert, args.tls_key):
        raise UsageError("--mesh: a peer of the mesh shows its certificate on every link: give "
                         "--tls-ca, --tls-cert and --tls-key (cosim run --mesh makes one per process)")
    use_mesh(listen, args.mesh_peer)


def load_process_scenario(args: argparse.Namespace, check_period: bool = False) -> tuple[Scenario, str]:
    scenario = load_scenario(args, loss=args.loss, check_period=check_period)
    return scenario, args.run_id or run_id_of(scenario.name)


def start_process(args: argparse.Namespace, name: str) -> tuple[Scenario, str]:
    """What every process of a run does first: SIGTERM as an exception, the bus policy and login,
    the scenario."""
    from orchestrator.run import lineage, scheduling

    exit_cleanly_on_sigterm()
    lineage.dump_stacks_on_signals()  # a crash or a hang leaves its stack in this process's log
    if args.launcher_pid is not None:  # started by cosim run or the bench: die with it
        # the run's private folder: its router's socket, or with --mesh the folder of its keys
        lineage.die_with_launcher(name, args.launcher_pid, args.endpoint, args.tls_key)
    if name != "recorder":  # before the session opens: Zenoh's threads inherit it
        scheduling.apply(name, scheduling.asked(args.sched))  # quietly nothing where the OS refuses
    use_mesh(args, args.endpoint)  # before anything is said, loaded or opened
    secure_bus(args, args.endpoint)
    log_in(args, name)
    scenario, run_id = load_process_scenario(args)
    if is_mesh_peer(args):  # the run's rules on its links
        from orchestrator.bus.access import participant_names
        from orchestrator.bus.session import use_peer_rules

        use_peer_rules(participant_names(scenario.followers, scenario.devices), run_id, args.endpoint)
    return scenario, run_id

def users_option(path: Path | None) -> dict[str, str] | None:
    from orchestrator.bus.access import CredentialsError, read_users

    if path is None:
        return None
    try:
        return read_users(path)
    except CredentialsError as exc:
        raise UsageError(f"--users: {exc}") from None


def bus_guarded(func: Any, client: bool = True) -> Any:
    """FUNC, with a session that cannot open (router down, TLS refused) reported in one line, exit 1.

    ``client``: a client process of a run, whose Zenoh runtimes are handed over to one
    (`CLIENT_RUNTIME`) unless ZENOH_RUNTIME says otherwise; never the router's process.
    """
    from orchestrator.bus.session import CLIENT_RUNTIME, BusConnectError

    def guarded(args: argparse.Namespace) -> int:
        if client:  # read by Zenoh when this process opens its first session
            os.environ.setdefault("ZENOH_RUNTIME", CLIENT_RUNTIME)
        try:
            return func(args)
        except BusConnectError as exc:
            print_error(args.command, str(exc))
            return EXIT_FAILED

    return guarded
