"""Command-line entries of the run's processes: run, orchestrator, agent, leader, record, router."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from orchestrator.bus.session import DEFAULT_ENDPOINT
from orchestrator.cli.common import (
    load_scenario,
    loss_argument,
    out_arguments,
    port_argument,
    prepare_out,
    run_id_argument,
    scenario_arguments,
)
from orchestrator.cli.process_options import (
    ROS2_ROUTER,
    SCHED_CHOICES,
    mesh_argument,
    process_arguments,
    realtime_arguments,
    realtime_policy,
    security_arguments,
    use_scheduling,
)
from orchestrator.cli.process_start import (
    bus_guarded,
    load_process_scenario,
    secure_bus,
    start_process,
    use_mesh,
    users_option,
)
from orchestrator.cli.report import (
    device_lines,
    print_error,
    print_realtime,
    print_recording,
    print_summary,
)
from orchestrator.errors import (
    TRACE_FILE,
    UsageError,
    exit_cleanly_on_sigterm,
    interrupted_exit_code,
)
from orchestrator.outputs import OutputRefused, make_own_folder


def cmd_orchestrator(args: argparse.Namespace) -> int:
    from orchestrator.run.lockstep import Orchestrator
    from orchestrator.run.pacing import percentiles_us

    policy = realtime_policy(args)
    scenario, run_id = start_process(args, "orchestrator")
    extra: dict[str, Any] = {}
    if args.bare:
        from orchestrator.bench.bare import bare_plants

        extra["plants"] = bare_plants
    orchestrator = Orchestrator(scenario, run_id, args.endpoint, realtime=args.realtime,
                                recorder=not args.no_recorder, realtime_policy=policy,
                                **extra)
    code = orchestrator.run()
    if args.stats:
        args.stats.write_text(json.dumps({"code": code, "step_time_us": percentiles_us(
            orchestrator.step_times), "realtime": orchestrator.realtime_report(),
            "stepping_monotonic_s": orchestrator.stepping}))
    return code


def cmd_agent(args: argparse.Namespace) -> int:
    from agents.node import ControllerFault
    from agents.process import log_traceback

    try:
        return _agent(args)
    except ControllerFault as fault:  # its __init__ raised: the traceback in the log, then the line
        log_traceback(fault)
        raise


def _agent(args: argparse.Namespace) -> int:
    from agents.process import AgentProcess

    scenario, run_id = start_process(args, f"agent-{args.id}")
    if args.id not in scenario.followers:
        raise UsageError(f"--id {args.id}: the scenario's followers are 1..{len(scenario.followers)}")
    node = None
    if args.bare:
        from orchestrator.bench.bare import BareNode

        node = BareNode(scenario.follower_node(args.id))
    return AgentProcess(scenario, args.id, run_id, args.endpoint, node=node).run()


def cmd_leader(args: argparse.Namespace) -> int:
    from leader.process import run_leader

    scenario, run_id = start_process(args, "leader")
    generator = None
    if args.bare:
        from orchestrator.bench.bare import bare_leader

        generator = bare_leader(scenario)
    return run_leader(scenario, run_id, args.endpoint, generator=generator)


def cmd_device(args: argparse.Namespace) -> int:
    from orchestrator.run.device import run_device

    # serving plant N makes it a device's, in this process's scenario as in the orchestrator's
    # (`cosim run --external plant-N` sets the same key): the digests of step −1 agree
    args.overrides = [*args.overrides, f"plants.{args.plant}.device=true"]
    scenario, run_id = start_process(args, f"plant-{args.plant}")
    return run_device(scenario, args.plant, run_id, args.endpoint, realtime=args.realtime)


def cmd_record(args: argparse.Namespace) -> int:
    from orchestrator.run.recorder import Recorder

    scenario, run_id = start_process(args, "recorder")
    prepare_out(args.out, scenario.name, force=True)
    writer = None
    if args.bare:
        from orchestrator.bench.bare import CountingWriter

        writer = CountingWriter()
    recorder = Recorder(scenario, run_id, args.out, endpoint=args.endpoint, writer=writer)  # type: ignore[arg-type]
    try:
        code = recorder.run()
    except KeyboardInterrupt as interrupt:
        recorder.finish()
        return interrupted_exit_code(interrupt)
    if (failure := recorder.failure()) is not None:  # disk full: said once, here
        print_error("record", f"the recording failed: {failure}; the trace is cut short there")
    return code


def cmd_router(args: argparse.Namespace) -> int:
    from orchestrator.bus.session import close_router, open_router
    from orchestrator.run.recorder import RecorderThread

    exit_cleanly_on_sigterm()
    use_mesh(args, args.listen)
    secure_bus(args, args.listen, option="--listen")
    users = users_option(args.users)
    recording = None
    if args.record is not None:
        scenario, run_id = load_process_scenario(args)
        prepare_out(args.record, scenario.name, force=True, option="--record")
    session = open_router(args.listen, users=users, mesh=bool(args.mesh))
    how = ("mutual TLS" if args.tls_ca else "no TLS") + (
        f", {len(users)} users with their own keys" if users else ", no users: anyone may publish")
    print(f"zenoh router listening on {args.listen} ({how}); Ctrl-C to stop", flush=True)
    if args.record is not None:
        recording = RecorderThread(scenario, run_id, args.record, session)
        print(f"recording run {run_id} into {args.record / TRACE_FILE}", flush=True)
    try:
        while recording is None or recording.running():
            time.sleep(0.2 if recording else 3600)
        if recording is not None and (failure := recording.failure()) is not None:
            print_error("router", f"the recording failed: {failure}; the trace is cut short there")
        print(f"run {run_id} recorded: {args.record / TRACE_FILE}; still routing, Ctrl-C to stop",
              flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        if recording is not None:
            recording.finish(timeout=0.0)
        if (trouble := close_router(session)) is not None:  # the trace is finished by now
            print_error("router", f"warning: {trouble}")
    return 0


def _plant_number(text: str) -> int:
    if not text.isdecimal() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"not a follower number (1, 2, ...): {text!r}")
    return int(text)


def _credentials_in(folder: Path) -> list[str]:
    """The users file and password files already in FOLDER (none if it is not a folder)."""
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if p.name == "users" or p.name.endswith(".password"))


def cmd_credentials(args: argparse.Namespace) -> int:
    from orchestrator.bus.access import new_passwords, participant_names, users_text, write_private

    scenario = load_scenario(args, loss=None)
    held = _credentials_in(args.out)
    if held and not args.force:
        what = [name for name in held if name == "users"]
        if passwords_held := len(held) - len(what):
            what.append(f"{passwords_held} password file{'s' if passwords_held > 1 else ''}")
        raise UsageError(f"--out {args.out}: already holds credentials ({' and '.join(what)}); use --force "
                         "to replace them (the runs that use them then need the new ones)")
    try:
        make_own_folder(args.out, 0o700)
    except OutputRefused as exc:
        raise UsageError(f"--out {exc}") from None
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot make this folder ({exc.strerror or exc})") from None
    passwords = new_passwords(participant_names(scenario.followers, scenario.devices))
    write_private(args.out / "users", users_text(passwords))
    for name, password in passwords.items():
        write_private(args.out / f"{name}.password", password + "\n")
    print(f"{args.out / 'users'}: for cosim router --users; "
          f"{args.out}/NAME.password: for each process's --password-file ({len(passwords)} participants)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from orchestrator import api

    exit_cleanly_on_sigterm()
    realtime_policy(args)  # refused without --realtime, before anything else
    sched = use_scheduling(args)
    if args.ros2 is not None:  # checked before the run's own inputs: it opens a session
        if not 0 <= args.ros2_domain <= 232:  # what ROS 2 allows as a ROS_DOMAIN_ID
            raise UsageError(f"--ros2-domain {args.ros2_domain}: a ROS_DOMAIN_ID is 0..232")
        _check_ros2_router(args.ros2)
    # every check of the input, before any process; the plug-in's import and the sampling check's
    # FMU steps are user code: first in a supervised child, under their deadline
    from orchestrator.run.supervision import run_supervised

    run_supervised(lambda: load_process_scenario(args, check_period=True) and None)
    run = api.launch_run(args.scenario, args.overrides, args.duration, args.seed, args.loss,
                         args.metrics_window, args.out, args.force, args.run_id, args.mesh,
                         args.realtime, realtime_policy(args), args.live_port if args.live else None,
                         args.port, users_option(args.users), ros2=args.ros2, ros2_domain=args.ros2_domain,
                         sched=sched, check_period=False, external=tuple(args.external))
    for warning in run.warnings:
        print_error("run", warning)
    if run.summary:
        print_summary(run.summary)
        print_recording(run.summary["recording"])
        if run.summary.get("realtime"):
            print_realtime(run.summary["realtime"])
        for line in device_lines(run.summary.get("devices")):
            print(line)
        print(f"trace: {run.trace}" + (f"\nsummary: {run.summary_path}" if run.summary_path else ""))
    if run.problem:
        print_error("run", run.problem)
    return run.code


def _check_ros2_router(endpoint: str) -> None:
    """One line unless ENDPOINT is allowed by the bus policy (loopback, or TLS) and a Zenoh router
    answers there; and unless rosbags and xxhash, which make rmw_zenoh's messages, are installed."""
    from orchestrator.bus.policy import EndpointRefused, check_endpoint, is_local

    if endpoint.startswith("tls/"):
        raise UsageError(f"--ros2 {endpoint}: the bridge speaks plain tcp/ to ROS 2's router on this "
                         "machine, as rmw_zenoh does; give tcp/localhost:PORT")
    try:
        check_endpoint(endpoint, None, option="--ros2")
    except EndpointRefused as exc:
        if is_local(endpoint):  # a malformed endpoint, say
            raise UsageError(str(exc)) from None
        # the bridge speaks plain tcp/ as rmw_zenoh does, which the bus policy allows on loopback only
        raise UsageError(f"--ros2 {endpoint}: refusing unauthenticated tcp/ off loopback; run cosim "
                         "on the machine of ROS 2's router (tcp/localhost:7447)") from None
    try:
        import rosbags  # noqa: F401
        import xxhash  # noqa: F401
    except ImportError:
        raise UsageError("--ros2 needs rosbags and xxhash: pip install 'cosim[ros2]'") from None
    import zenoh

    from orchestrator.bus.session import session_config

    try:
        zenoh.open(session_config(connect=[endpoint], mode="client")).close()
    except zenoh.ZError:
        raise UsageError(f"--ros2 {endpoint}: no Zenoh router answers there (start ROS 2's: "
                         "ros2 run rmw_zenoh_cpp rmw_zenohd)") from None


def add_commands(sub: Any) -> None:
    p = sub.add_parser("run", help="the distributed co-simulation: every node its own process")
    process_arguments(p, bare=False)
    out_arguments(p)
    realtime_arguments(p)
    p.add_argument("--sched", choices=SCHED_CHOICES, default=None, metavar="off|fifo|pin|fifo,pin",
                   help="scheduling as real-time rigs do it: fifo (SCHED_FIFO priorities: "
                        "orchestrator, router, agents and leader above everything else; the recorder "
                        "normal), pin (each process on one CPU, spread), fifo,pin, or off (the "
                        "default). Where the OS refuses (not root, no CAP_SYS_NICE) the run goes on "
                        "unchanged")
    p.add_argument("--external", action="append", default=[], metavar="ROLE",
                   help="a participant this run does not start: leader or agent-N, which joins by "
                        "itself as docs/WIRE.md says (repeatable); the run prints how to join and "
                        "waits for it up to simulation.join_timeout")
    p.add_argument("--live", action="store_true",
                   help="serve the run over the Foxglove WebSocket protocol on localhost")
    p.add_argument("--live-port", type=port_argument, default=8765, help="port of --live (default 8765)")
    p.add_argument("--ros2", default=None, metavar="ENDPOINT", nargs="?", const=ROS2_ROUTER,
                   help="publish each arm's and the leader's sensor_msgs/JointState to ROS 2 through the "
                        f"Zenoh router of rmw_zenoh at ENDPOINT (default {ROS2_ROUTER}), with rmw_zenoh's "
                        "keys, attachments and liveliness tokens (needs rosbags and xxhash; not tried "
                        "against ROS 2 itself)")
    p.add_argument("--ros2-domain", type=int, default=0, metavar="ID",
                   help="the ROS_DOMAIN_ID of --ros2 (default 0)")
    p.add_argument("--port", type=port_argument, default=None,
                   help="listen on this loopback TCP port, e.g. to attach a process of your own "
                        "(default: a Unix socket in a folder only you can enter; every user of the "
                        "machine can connect to a TCP port)")
    p.add_argument("--users", type=Path, default=None, metavar="FILE",
                   help="the run's users and passwords (cosim credentials; owner-only) instead of "
                        "fresh ones, e.g. to attach a process of your own as one of them")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("credentials", help="a users file for cosim router --users and one password "
                       "file per process (--password-file), for runs started by hand")
    scenario_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="folder for users and NAME.password")
    p.add_argument("--force", action="store_true", help="replace the credentials already in --out")
    p.set_defaults(func=cmd_credentials)

    p = sub.add_parser("orchestrator", help="the lockstep master (one process of a run)")
    process_arguments(p)
    realtime_arguments(p)
    p.add_argument("--no-recorder", action="store_true", help="(benchmarks) run without a recorder")
    p.add_argument("--stats", type=Path, default=None, help="(benchmarks) write step timings here")
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_orchestrator))

    p = sub.add_parser("agent", help="one follower's controller (one process of a run)")
    process_arguments(p)
    p.add_argument("--id", type=int, required=True, help="follower number 1..N")
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_agent))

    p = sub.add_parser("leader", help="the leader's command generator (one process of a run)")
    process_arguments(p)
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_leader))

    p = sub.add_parser("device", help="serve one follower's plant from its FMU as a device of its "
                       "own (plants.N.device): a stand-in rig in its own process and clock")
    process_arguments(p)
    p.add_argument("--plant", type=_plant_number, required=True, metavar="N",
                   help="the follower whose plant this device serves (1..N)")
    p.add_argument("--realtime", action="store_true",
                   help="answer each torque no earlier than its own clock reaches the step's end, "
                        "(k + 1) x the control period after go, as a real arm would")
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_device))

    p = sub.add_parser("record", help="the recorder as a client process of its own (a recorder on "
                       "another machine; `cosim router --record` saves a socket crossing per message)")
    process_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="folder for trace.mcap")
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_record))

    p = sub.add_parser("router", help="a Zenoh router for runs started by hand, optionally recording one")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT,
                   help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}; tls/ off loopback)")
    p.add_argument("--record", type=Path, default=None, metavar="DIR",
                   help="record the run into DIR/trace.mcap, on the router's own session (give the "
                        "scenario and --run-id as to the other processes)")
    scenario_arguments(p)
    loss_argument(p)
    p.add_argument("--run-id", type=run_id_argument, default=None,
                   help="run id: letters, digits, _ and - (default: the scenario's name)")
    p.add_argument("--users", type=Path, default=None, metavar="FILE",
                   help="admit only these users (cosim credentials), each publishing only its own "
                        "keys; without it anyone who reaches the router may publish anything")
    mesh_argument(p)
    security_arguments(p)
    p.set_defaults(func=bus_guarded(cmd_router, client=False))
