"""`cosim run`: start the listening endpoint and every process of a run, watch them, clean up.

Order: router and recorder (both in this process: the recorder subscribes on
the router's own session, so its copy of each message never crosses a
socket; the router admits only the run's participants, each with a fresh
password and rights on its own keys only), then the leader, the agents and
the orchestrator as processes, each handed its password on its stdin. The orchestrator waits for everyone's
liveliness token and the step −1 handshake (orchestrator/bus/handshake.py) before step 0;
with ``--mesh`` the children are peers whose links `mesh_plan` fixes here. When it exits, the others finish by
themselves (the end-of-run event); whatever is still running after a grace
period is terminated, so no process is left. A signal during that clean-up
kills what is left at once (`Children.on_signal`). The command line prints
what `launch` returns (`Outcome`); summary.json is written first, before the router closes, so
that nothing a router close does (one that an outsider's half-open TCP link holds until it times
out) can lose it or change the run's outcome.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.divergence import outcome_of
from orchestrator.bus.access import ROUTER_NAME, users_text, write_private
from orchestrator.bus.faults import FaultPlan, fault_plan
from orchestrator.bus.policy import TlsFiles
from orchestrator.bus.session import close_router, mesh_plan, open_router
from orchestrator.bus.topics import Topics
from orchestrator.errors import (
    EXIT_DIVERGED,
    EXIT_WRITE_FAILED,
    TRACE_FILE,
    interrupted_exit_code,
    write_failure,
)
from orchestrator.outputs import make_own_folder
from orchestrator.run import scheduling
from orchestrator.run.children import Children, Progress
from orchestrator.run.joins import WrongRunWatch
from orchestrator.run.recorder import RecorderThread
from orchestrator.run.summary import why_incomplete, write_summary
from orchestrator.run.verdicts import blame, startup_exit
from orchestrator.scenario import Scenario
from orchestrator.trace.metadata import gains_report
from orchestrator.trace.metrics import trace_metrics
from orchestrator.trace.reader import read_metadata
from orchestrator.trace.writer import adopt_partial

GRACE_S = 15.0  # for the others to finish after the orchestrator exits
ORCHESTRATOR_VERDICT_S = 3.0  # after a child failed, for the orchestrator to say why
RECORDER_FINISH_S = 15.0  # for the recorder to record the end of the run and close the file


@dataclass(frozen=True)
class RunRequest:
    """What `cosim run` was asked for, checked by the command line."""

    scenario: Scenario
    run_id: str
    out: Path
    endpoint: str  # the endpoint the router listens on: a Unix socket in `sockets`, or loopback TCP
    child_arguments: list[str]  # what every child gets: scenario, run id, endpoint, overrides...
    passwords: dict[str, str]  # participant -> its password for this run (bus/access.py)
    realtime: bool = False
    realtime_policy: str = "warn"
    live_port: int | None = None  # serve --live on this port
    mesh: bool = False  # the children are peers linked to each other (--mesh, in child_arguments too)
    peers_endpoint: str | None = None  # with mesh: where the peers link to the router (mutual TLS)
    sockets: Path | None = None  # the run's private folder: the router's socket, the mesh's certificates
    ros2: str | None = None  # --ros2: the Zenoh router of ROS 2 (rmw_zenohd) to publish JointStates to
    ros2_domain: int = 0  # its ROS_DOMAIN_ID
    sched: str | None = None  # --sched for the router's threads and every child (None: off)
    # --external: participants this run does not start; each joins by itself (docs/WIRE.md)
    external: tuple[str, ...] = ()


@dataclass
class Outcome:
    """How a run ended: the exit code, the summary (None if no trace was written), and what to say."""

    code: int
    trace: Path
    summary: dict[str, Any] | None = None
    problem: str | None = None
    warnings: list[str] = field(default_factory=list)
    summary_path: Path | None = None  # summary.json, written before the router closed


def launch(request: RunRequest) -> Outcome:
    for stale in ("summary.json", "recording.json"):
        (request.out / stale).unlink(missing_ok=True)
    make_own_folder(request.out / "logs")  # a real folder of ours, not a link another user left
    peers = _peers(request)
    identities: dict[str, TlsFiles] = {}
    if request.mesh:  # a certificate for each peer and the router (docs/MULTIHOST.md, "The peer mesh")
        from orchestrator.bus.certs import run_certificates

        identities = run_certificates(request.sockets or request.out, [*peers, ROUTER_NAME])
    router = open_router(request.endpoint, tls=identities.get(ROUTER_NAME), users=request.passwords,
                         run_id=request.run_id, mesh=request.mesh, peers_listen=request.peers_endpoint,
                         certified=peers if request.mesh else None)
    # the router's threads as --sched asks; this thread, the recorder's and the live view's
    # (started from it below) stay under the normal scheduler
    scheduling.apply_to_router(scheduling.asked(request.sched), keep_normal=[threading.get_native_id()])
    children = Children(request.out / "logs")
    previous = children.take_signals()
    outcome: Outcome | None = None
    try:
        outcome = _run_on(router, children, request, identities)
        return outcome
    finally:
        # last: the summary is on disk and the recording closed, whatever the close does (a
        # signal meanwhile kills what is left, as in the rest of the clean-up)
        if (trouble := close_router(router)) is not None:
            if outcome is not None:
                outcome.warnings.append(f"warning: {trouble}")
            else:
                print(f"cosim run: warning: {trouble}", file=sys.stderr, flush=True)
        children.give_back_signals(previous)


def _run_on(router: Any, children: Children, request: RunRequest,
            identities: dict[str, TlsFiles]) -> Outcome:
    """The run on the router's session, up to its summary.json written."""
    scenario, out = request.scenario, request.out
    progress = live = recorder = ros2 = None
    started = time.perf_counter()
    code, problem = 0, None
    fault = fault_plan("launcher")  # None but in tests of faults
    try:
        if fault is not None:
            fault.tick()
        progress = Progress(router, Topics(request.run_id), scenario.steps, scenario.h,
                            processes=len(scenario.followers) + len(scenario.devices) + 2
                            - len(set(request.external)),
                            children=children)
        if request.live_port is not None:
            from orchestrator.run.live import LiveView

            live = LiveView(router, scenario, Topics(request.run_id), request.live_port)
            progress.say(f"live view: Foxglove WebSocket on {live.url} (the token is its login)")
            if not live.loopback.private:
                progress.say(f"live view: warning: the viewer server's inner port 127.0.0.1:"
                             f"{live.server.port} is open to every local user: {live.loopback.why_not}")
        if request.ros2 is not None:
            from orchestrator.run.ros2_live import Ros2Bridge

            ros2 = Ros2Bridge(router, scenario, Topics(request.run_id), request.ros2, request.ros2_domain)
            progress.say(f"ROS 2: JointStates to the Zenoh router on {request.ros2} "
                         f"(domain {request.ros2_domain}, rmw_zenoh's keys)")
        recorder = RecorderThread(scenario, request.run_id, out, router,
                                  external=set(request.external))
        if request.external:  # one that joins another run is named at once
            WrongRunWatch(router, request.run_id, set(request.external))
        if request.mesh:
            progress.say("the processes are a peer mesh: direct links, mutual TLS (--no-mesh: "
                         "through the router)")
        for name in request.external:  # how to join, before the others start waiting for it
            progress.say(invite(request, name))
        start_children(children, request, identities)
        problem = supervise(children, progress, scenario.simulation.on_agent_loss == "abort", fault,
                            recorder)
        if not progress.said:  # how each process lost on the way was lost, before any is stopped
            progress.settle()
        if recorder.failure() is not None:
            code = EXIT_WRITE_FAILED  # the others are stopped at once, below
        elif children.procs["orchestrator"].poll() is not None:  # else it is stuck: stop it now
            children.wait_all(GRACE_S)
    except KeyboardInterrupt as interrupt:
        code = interrupted_exit_code(interrupt)
        problem = "interrupted"
    finally:
        # from here on a signal kills the children at once instead of raising (Children.on_signal)
        children.stopping = True
        if progress is not None:
            progress.close()
        if live is not None:
            live.close()
        # every process first; the recorder then finishes by itself once it has recorded the
        # end of the run and everyone's counts, and is only told to if it does not
        children.stop()
        if ros2 is not None and (trouble := ros2.close()) is not None:
            print(f"cosim run: warning: {trouble}", file=sys.stderr, flush=True)
        if recorder is not None:
            recorder.finish(RECORDER_FINISH_S)
            adopt_partial(out / TRACE_FILE)  # a recorder that never ended: its trace, cut short
    failed = recorder.failure() if recorder is not None else None
    outcome = report(request, children, problem, code, time.perf_counter() - started, failed,
                     progress)
    if outcome.summary is not None:
        try:
            outcome.summary_path = write_summary(out, outcome.summary)
        except OSError as exc:  # one line, with the run's own problem, if any
            unwritten = f"summary.json not written: {write_failure(exc, out / 'summary.json')}"
            outcome.problem = f"{outcome.problem}; {unwritten}" if outcome.problem else unwritten
            outcome.code = outcome.code or EXIT_WRITE_FAILED
    return outcome


def _starting_order(scenario: Scenario) -> list[str]:
    """The children's names in the order they start: the orchestrator last, once every other
    process it waits for is on its way."""
    return ["leader", *(f"agent-{i}" for i in scenario.followers),
            *(f"plant-{i}" for i in scenario.devices), "orchestrator"]


def _peers(request: RunRequest) -> list[str]:
    """The children this run starts, in starting order: with ``--mesh``, the mesh's peers."""
    return [name for name in _starting_order(request.scenario) if name not in request.external]


def start_children(children: Children, request: RunRequest, identities: dict[str, TlsFiles]) -> None:
    """Each child gets its password on its stdin (``--password-file -``): not on its command
    line, which every user of the machine can read, nor in a file or its environment. With
    ``--mesh``, each peer also gets the certificate of its name (``identities``, in the run's
    private folder: orchestrator/bus/certs.py), and the other peers' passwords after its own
    (see `orchestrator.bus.session.use_credentials`)."""
    common = [*request.child_arguments, "--password-file", "-"]
    devices = request.scenario.devices  # each a process of its own (docs/WIRE.md §8)
    peers = _peers(request)
    users, links = "", dict.fromkeys(_starting_order(request.scenario), [])
    if request.mesh:
        # Zenoh's password check on a link between peers needs the passwords of those that
        # dial on the side that listens; who is who on those links is the certificate's word
        users = "\n" + users_text({name: request.passwords[name] for name in peers}).rstrip("\n")
        links = mesh_plan(peers)

    def start(name: str, argv: list[str]) -> None:
        if name in request.external:
            return  # it joins by itself (`invite`)
        identity = identities[name].options() if name in identities else []
        children.start(name, [*argv, *links[name], *identity], secret=request.passwords[name] + users)

    start("leader", ["leader", *common])
    for i in request.scenario.followers:
        start(f"agent-{i}", ["agent", *common, "--id", str(i)])
    pacing = ["--realtime", "--realtime-policy", request.realtime_policy] if request.realtime else []
    for i in devices:  # paced by its own clock when the run is
        start(f"plant-{i}", ["device", *common, "--plant", str(i), *pacing[:1]])
    start("orchestrator", ["orchestrator", *common, *pacing])


def invite(request: RunRequest, name: str) -> str:
    """The line that tells an outside participant how to join (docs/WIRE.md): the endpoint, the
    run id, its user and its password, in a file of the run's folder readable by this user only."""
    password = request.out / f"{name}.password"
    write_private(password, request.passwords[name] + "\n")
    wait = request.scenario.simulation.join_timeout
    return (f"external {name}: join run {request.run_id} at {request.endpoint} as user {name}, "
            f"password in {password} (docs/WIRE.md); step 0 waits for it up to {wait:g} s "
            f"(simulation.join_timeout)")


def supervise(children: Children, progress: Progress, abort_on_loss: bool,
              fault: FaultPlan | None = None, recorder: RecorderThread | None = None) -> str | None:
    """Wait for the orchestrator, showing progress; return what went wrong, if anything.
    A recording that failed (disk full) ends the wait at once: a run on would record nothing."""
    orchestrator = children.procs["orchestrator"]
    while orchestrator.poll() is None:
        if fault is not None:
            fault.tick()
        progress.update()
        if (early := startup_exit(children, progress)) is not None:
            return early
        if recorder is not None and (failure := recorder.failure()) is not None:
            return (f"the recording failed at t = {progress.simulated_s():.3f} s: {failure}; "
                    "the run was stopped, its trace cut short there (cosim repair mends it)")
        # under hold/zero a lost agent is the orchestrator's business, not a failure
        failed = [n for n in children.failed()
                  if n != "orchestrator" and (abort_on_loss or not n.startswith("agent-"))]
        if failed:
            # the orchestrator notices too and says more (which step, which policy)
            try:
                orchestrator.wait(timeout=ORCHESTRATOR_VERDICT_S)
            except subprocess.TimeoutExpired:
                return children.failure(failed[0])
            break
        time.sleep(0.2)
    progress.update()
    if orchestrator.returncode == 0:
        return None
    return blame(children, progress, children.failure("orchestrator"))


def report(request: RunRequest, children: Children, problem: str | None, code: int,
           wall: float, recording_failed: str | None = None,
           progress: Progress | None = None) -> Outcome:
    """summary.json's content from the trace, and the exit code."""
    scenario, trace = request.scenario, request.out / TRACE_FILE
    if not trace.exists():
        return Outcome(code or 1, trace, problem=f"no trace was written ({problem})")
    meta = read_metadata(trace)
    end = meta.get("end") or {}
    if end.get("diverged") and not code:  # the orchestrator's verdict, said as it is
        problem, code = str(end.get("outcome")), EXIT_DIVERGED
    lost = {f"agent-{i}" for i in end.get("lost_agents", [])}
    for name in children.failed():
        if problem is None and name not in lost:
            problem = children.failure(name)
    metrics, _ = trace_metrics(trace, window_s=scenario.simulation.metrics_window)
    recording = meta.get("recording", {"published": None, "recorded": None, "complete": False})
    if recording_failed is not None:  # no check: the recorder stopped where the disk filled
        recording = {**recording, "complete": False, "failed": recording_failed}
        if problem is None:  # it filled as the trace was being finished: the run itself ended
            problem, code = f"the recording failed as it finished: {recording_failed}", EXIT_WRITE_FAILED
    summary: dict[str, Any] = {"mode": "distributed", "scenario": scenario.name, "run_id": request.run_id,
                               **metrics, "wall_time_s": wall, "stepping_s": end.get("stepping_s"),
                               "gains": gains_report(scenario),
                               "recording": recording, "processes": len(children.procs) + 1,
                               "pids": {n: p.pid for n, p in children.procs.items()},
                               "launcher_cpu_s": time.process_time(),  # router and recorder live here
                               "error": problem, "outcome": outcome_of(problem),
                               "diverged": end.get("diverged")}
    outcome = Outcome(code, trace, summary, problem)
    if request.realtime and end:
        summary["realtime"] = end.get("realtime")
    if end.get("devices"):  # the device-served plants' latency and missed deadlines (WIRE.md §8)
        summary["devices"] = end["devices"]
    if lost:
        summary["lost_agents"] = sorted(lost)
        causes = [said for name in sorted(lost)
                  if progress is not None and name in progress.vanished
                  and (said := progress.said.get(name)) is not None]
        outcome.warnings.append(f"warning: {', '.join(sorted(lost))} lost during the run"
                                + "".join(f" ({said})" for said in causes)
                                + f"; policy {end.get('policy')} kept the run going")
    if problem:
        outcome.code = code or 1
    elif not recording.get("complete"):
        outcome.problem = f"the recording is incomplete: {why_incomplete(recording)}"
        outcome.code = 1
    return outcome
