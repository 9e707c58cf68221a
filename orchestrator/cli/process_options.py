"""The options the run's processes share (scenario, --bare, --mesh, --realtime, --sched, the bus's
security) and the checks of what they were given that need more than argparse."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from orchestrator.bus.session import DEFAULT_ENDPOINT
from orchestrator.cli.common import loss_argument, run_id_argument, scenario_arguments
from orchestrator.cli.report import print_error
from orchestrator.errors import UsageError


def process_arguments(p: argparse.ArgumentParser, bare: bool = True) -> None:
    scenario_arguments(p)
    if bare:
        p.add_argument("--bare", action="store_true",
                       help="(benchmarks) the same messages without the work: no FMU, maths or MCAP")
    loss_argument(p)
    p.add_argument("--run-id", type=run_id_argument, default=None,
                   help="run id: letters, digits, _ and - (default: the scenario's name)")
    mesh_argument(p)
    if not bare:
        return  # cosim run: the launcher hosts the router (--port) and gives each process its links
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                   help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})")
    p.add_argument("--sched", choices=SCHED_CHOICES, default=None, metavar="off|fifo|pin|fifo,pin",
                   help="this process's scheduling, as cosim run --sched (which hands its own to "
                        "every child on this option: the environment turns nothing on)")
    # internal: the pid of the launcher (cosim run, cosim bench) this process dies with
    p.add_argument("--launcher-pid", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--mesh-listen", default=None, metavar="ENDPOINT",
                   help="with --mesh: the endpoint (tls/127.0.0.1:PORT, mutual TLS with this "
                        "process's --tls-* identity) this process listens on for its peers")
    p.add_argument("--mesh-peer", action="append", default=[], metavar="ENDPOINT",
                   help="with --mesh: a peer to link to (repeat it; each pair needs one side "
                        "to dial the other)")


def mesh_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mesh", action=argparse.BooleanOptionalAction, default=None,
                   help="loopback only: the run's processes as Zenoh peers with direct links to each "
                        "other (one hop instead of two through the router), mutual TLS with a "
                        "certificate per process, each peer holding its links to the router's rules "
                        "(docs/MULTIHOST.md, The peer mesh); cosim run: the default with --realtime, "
                        "--no-mesh to run through the router")


def realtime_arguments(p: argparse.ArgumentParser) -> None:
    from orchestrator.run.pacing import POLICIES

    p.add_argument("--realtime", action="store_true",
                   help="pace step k to start at k x the control period on the wall clock (monotonic)")
    p.add_argument("--realtime-policy", choices=POLICIES, default=None,
                   help="with --realtime: when a step starts more than one period late: warn (keep the "
                        "schedule and catch up), abort (stop the run), skip (move the schedule on by "
                        "the lost time); default warn")


SCHED_CHOICES = ("off", "fifo", "pin", "fifo,pin")
ROS2_ROUTER = "tcp/localhost:7447"  # where rmw_zenoh's router (rmw_zenohd) listens by default


def use_scheduling(args: argparse.Namespace) -> str | None:
    """--sched for every process of the run, handed to each child on its command line
    (orchestrator/run/scheduling.py); None for off. Off unless asked: at a period the machine
    does not hold, processes at real-time priority that catch up on late steps take 95 % of
    every core (kernel.sched_rt_runtime_us), and the user's shell, the recorder and everything
    else share the 5 % left until the run ends. ``COSIM_SCHED`` in the environment, which
    earlier versions read, turns nothing on: a warning says so."""
    from orchestrator.run.scheduling import OLD_ENV

    if os.environ.get(OLD_ENV):
        print_error("run", f"warning: {OLD_ENV}={os.environ[OLD_ENV]} in the environment is ignored "
                           "(scheduling is --sched only)")
    return None if args.sched in (None, "off") else args.sched


def realtime_policy(args: argparse.Namespace) -> str:
    """--realtime-policy, refused without --realtime (it would be accepted and do nothing)."""
    if args.realtime_policy is not None and not args.realtime:
        raise UsageError(f"--realtime-policy {args.realtime_policy}: only with --realtime (a run "
                         "that is not paced is never late)")
    return args.realtime_policy or "warn"


def security_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus security (docs/MULTIHOST.md)")
    g.add_argument("--tls-ca", type=Path, default=None, metavar="PEM",
                   help="the run's CA certificate; required with a tls/ endpoint")
    g.add_argument("--tls-cert", type=Path, default=None, metavar="PEM",
                   help="this host's certificate, signed by the CA")
    g.add_argument("--tls-key", type=Path, default=None, metavar="PEM", help="its private key")
    g.add_argument("--insecure", action="store_true",
                   help="allow plain tcp/ off loopback (unauthenticated; a trusted network only)")
    g.add_argument("--password-file", type=Path, default=None, metavar="FILE",
                   help="log in to a router that has users (cosim router --users) with the password "
                        "in FILE (owner-only); - reads it from stdin, as cosim run hands it over")
