"""`cosim orchestrator`: the lockstep master. It owns the FMUs and the clock.

Before step 0, the step −1 handshake (orchestrator/bus/handshake.py): everyone has heard
from each of its sources. Step k (docs/ARCHITECTURE.md, "One step"): publish the clock
tick and each plant's measured state at t_k, wait until every agent's control for step k
has arrived, then step every FMU over [t_k, t_k + h] with those torques held. Waiting blocks on the inbox
with the step deadline as timeout; an agent whose liveliness token vanishes
or that misses the deadline is a fault, handled by `on_agent_loss`, unless the router itself
answers nothing (orchestrator/run/stalls.py).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents import usercode
from agents.divergence import Diverged, check_states
from orchestrator.bus.codec import clock_message, control_message, control_problem, decode, encode
from orchestrator.bus.handshake import Handshake
from orchestrator.bus.mailbox import Received
from orchestrator.bus.participant import END, Participant
from orchestrator.bus.session import open_router
from orchestrator.bus.truths import per_plant, truth_bundle
from orchestrator.errors import EXIT_DIVERGED
from orchestrator.run.devices import DeviceFault, Devices
from orchestrator.run.joins import ROUTER, WRONG_RUN
from orchestrator.run.late_agents import abort_line, loss_reasons
from orchestrator.run.pacing import Pacing, RealtimeLost, percentiles_us
from orchestrator.run.plants import (
    PlantFault,
    close_plants,
    open_local_plants,
    plant_messages,
    step_plant,
)
from orchestrator.run.stalls import PROBE_TIMEOUT_S, StallLog, launcher_note, silent_router
from orchestrator.run.supervision import on_hang, start_watchdog
from orchestrator.run.timing import DurationHistogram
from orchestrator.scenario import Scenario

# the bench's lever only (docs/BENCHMARKS.md, "Levers"): DIR = this process hosts the run's router
# on its endpoint, and the recorder on the router's session, recording into DIR
HOST_ROUTER_ENV = "COSIM_BENCH_HOST_ROUTER"
LIVELINESS_GRACE_S = 0.3  # a token gone this long means its process is gone


class RunFault(Exception):
    """A fault that ends the run; the message is the one line a user sees."""


class Orchestrator:
    def __init__(self, scenario: Scenario, run_id: str, endpoint: str, realtime: bool = False,
                 recorder: bool = True, plants: Callable[[Scenario], dict[int, Any]] = open_local_plants,
                 realtime_policy: str = "warn") -> None:
        self.scenario = scenario
        hosted = os.environ.get(HOST_ROUTER_ENV)
        self.router = open_router(endpoint) if hosted else None
        self.me = Participant("orchestrator", run_id, endpoint, session=self.router)
        self.hosted_recorder = None
        if hosted and recorder and self.router is not None:
            from orchestrator.run.recorder import RecorderThread  # the bench's lever only

            self.hosted_recorder = RecorderThread(scenario, run_id, Path(hosted), self.router)
        self.endpoint = endpoint
        self.followers = scenario.followers
        self.graph = scenario.graph
        self.policy = scenario.simulation.on_agent_loss
        self.deadline = scenario.simulation.step_deadline
        self.pacing = Pacing(scenario.h, realtime_policy) if realtime else None
        self.recorder = recorder  # False only for benchmarks of the lockstep without recording
        self.open_plants = plants  # the FMUs; stand-ins only to measure the bus's ceiling (cosim bench)
        self.step_times = DurationHistogram()  # wall seconds of each whole step
        self.stalls = StallLog()  # the steps that took far longer than the rest: where, and whose
        self.last_control_from: int | None = None  # the agent whose control of the step came last
        # monotonic clock (system-wide) at step 0 and after the last step: `cosim bench`'s CPU budget
        self.stepping: tuple[float, float] | None = None
        self.control_key = {self.me.topics.agent_control(i): i for i in self.followers}
        self.agent_name = {i: f"agent-{i}" for i in self.followers}
        self.alive: set[str] = set()
        self.vanishing: dict[str, float] = {}  # participant -> when its token went away
        self.lost: set[int] = set()
        self.last_torque = {i: 0.0 for i in self.followers}
        self.event_prefix = self.me.topics.events("")
        self.leader_step = -1  # the last step the leader published x_0 for
        self.devices = Devices(self.me, scenario)  # the plants a device serves (docs/WIRE.md §8)
        self.handshake = Handshake(self.me, self.expected_participants(), scenario.leaves)
        self.me.trusted_by_key = frozenset({self.me.topics.events(ROUTER)})  # a wrong run id, named
        self.handshake_s: float | None = None  # how long the step −1 handshake took

    def expected_participants(self) -> set[str]:
        core = {"recorder", "leader"} if self.recorder else {"leader"}
        return core | {f"agent-{i}" for i in self.followers} | self.devices.names()

    def _note_liveliness(self, received: Received) -> None:
        """A token came or went. A vanished token counts only if it stays away for
        LIVELINESS_GRACE_S: in a peer mesh a token can be withdrawn and declared
        again over another link while its process lives on (seen once in a
        45-minute soak on a machine loaded 10x over its cores)."""
        name, alive = self.me.track(received), received.alive
        if alive:
            self.alive.add(name)
            self.vanishing.pop(name, None)
        else:
            self.vanishing.setdefault(name, time.monotonic())

    def _confirm_losses(self) -> None:
        if not self.vanishing:  # the common case, after every sample of every step
            return
        now = time.monotonic()
        for name, since in list(self.vanishing.items()):
            if now - since < LIVELINESS_GRACE_S:
                continue
            del self.vanishing[name]
            self.alive.discard(name)
            # `vanished`: the launcher (cosim run) then says how the process ended, which it sees
            if name.startswith("agent-"):
                # the bus cannot tell a process gone from a session the router dropped
                self._agent_lost(int(name.split("-")[1]), "its liveliness token vanished (its "
                                 "process gone, or its session dropped)", vanished=name)
            elif name == "leader":
                self.me.event("error", "leader_lost", "the leader process vanished", vanished=name)
                raise RunFault("the leader process vanished")
            elif name.startswith("plant-"):  # a device (docs/WIRE.md §8)
                self.me.event("error", "device_lost", f"{name} vanished", vanished=name)
                raise RunFault(f"{name} vanished: its liveliness token went away (its device "
                               "process gone, or its session dropped)")
            elif name == "recorder":  # a thread of the launcher's, in cosim run
                raise RunFault(f"the recorder vanished{launcher_note()}")

    def _wait_budget(self, deadline: float) -> float:
        """Seconds to wait for the next sample: until the deadline or the next loss to confirm."""
        until = deadline if not self.vanishing else min(
            [deadline, *(since + LIVELINESS_GRACE_S for since in self.vanishing.values())])
        return max(0.0, until - time.monotonic())

    def _agent_lost(self, i: int, why: str, step: int | None = None, abort: bool = True,
                    **extra: Any) -> None:
        """``abort``: False to only say it (the caller raises for several at once)."""
        if i in self.lost:
            return
        message = f"agent {i} lost: {why}"
        self.me.event("error", "agent_lost", message, step=step, agent=i, on_agent_loss=self.policy,
                      wall_time=time.time(), **extra)
        if self.policy == "abort":
            if abort:
                raise RunFault(message)
            return
        self.lost.add(i)
        print(f"orchestrator: {message}; policy {self.policy}: continuing", file=sys.stderr)

    def wait_for_participants(self) -> None:
        """Step −1: everyone's token is up and everyone has heard a hello from each of its sources
        (orchestrator/bus/handshake.py); then say go. Anything else that came meanwhile is left
        for the lockstep."""
        expected, handshake = self.expected_participants(), self.handshake
        wait = self.scenario.simulation.join_timeout
        deadline = time.monotonic() + wait
        kept = []
        while not (expected <= self.alive and handshake.ready(expected)):
            budget = min(self._wait_budget(deadline), handshake.say())
            received = self.me.receive(timeout=budget)
            self._confirm_losses()
            if received is None and time.monotonic() < deadline:
                continue
            if received is None:
                if missing := ", ".join(sorted(expected - self.alive)):
                    raise RunFault(f"startup: no sign of {missing} after {wait:g} s "
                                   f"(simulation.join_timeout)")
                raise RunFault(f"startup: the step -1 handshake did not complete after "
                               f"{wait:g} s; not heard: {handshake.unmatched(expected)}")
            if received.alive is not None:
                self._note_liveliness(received)
            elif received.key == self.me.topics.events(ROUTER):  # only the router puts there
                if (event := decode(received.payload) or {}).get("kind") == WRONG_RUN:
                    raise RunFault(f"startup: {event.get('message')}")
            elif not handshake.note(received):
                kept.append(received)
            elif problem := handshake.disagreement():  # before step 0, never after
                raise RunFault(f"startup: {problem}")
        handshake.say(go=True)
        handshake.finish()
        self.me.give_back(kept)
        self.handshake_s = time.monotonic() - handshake.began
        print(f"orchestrator: step -1 handshake complete in {self.handshake_s:.3f} s "
              f"({len(expected)} participants)", file=sys.stderr, flush=True)

    def _check_agent_event(self, received: Received) -> None:
        """An agent's numerical fault (a control not finite: the run diverged) or its controller's
        failure stops the run whatever the loss policy."""
        event = decode(received.payload) or {}
        source = received.key[len(self.event_prefix):]  # the key says who: the router checks it
        if (event.get("kind") in ("numerical", "controller") and source.startswith("agent-")
                and self.me.sent_by(received, source)):
            step, t, what = event.get("step"), event.get("t"), event.get("what")
            if isinstance(step, int) and isinstance(t, int | float) and isinstance(what, str):
                raise Diverged(step, t, what)
            raise RunFault(str(event.get("message")))

    def _late_agents(self, k: int, missing: list[int]) -> None:
        """At the step deadline: each agent with no control is lost, unless it may only be
        waiting on another late one (orchestrator/run/late_agents.py); under abort, one line
        names them all and ends the run."""
        late = [f"agent-{j}" for j in missing]
        for i, why in loss_reasons(self.graph, k, missing, self.deadline):
            self._agent_lost(i, why, step=k, abort=False, late=late)
        if self.policy == "abort":
            raise RunFault(abort_line(self.graph, k, missing, self.deadline))

    def _contract_broken(self, i: int, k: int, what: str) -> None:
        """An agent's own message (its nonce) that breaks docs/WIRE.md: the run ends, whatever
        the loss policy (a participant that says wrong things is not merely late)."""
        line = f"agent {i} broke the wire contract at step {k}: {what} (docs/WIRE.md §3, §4.3)"
        self.me.event("error", "contract", line, step=k, t=k * self.scenario.h, agent=i)
        raise RunFault(line)

    def _note_leader(self, received: Received) -> None:
        tick = clock_message(received.payload)  # only its step and t matter here
        if tick is None or not self.me.sent_by(received, "leader"):
            self.me.reject(received.key, "not a leader state of the leader")
            return
        self.leader_step = max(self.leader_step, tick["step"])

    def _check_leader(self, k: int, missing: list[int]) -> None:
        """At the step deadline: a leader that has not sent x_0(t_k) is the one that hangs, not
        the pinned agents that wait on it (nor theirs): the run cannot go on without it."""
        if self.leader_step >= k:
            return
        waiting = ", ".join(map(str, missing))
        raise RunFault(f"the leader sent no state for step {k} within the {self.deadline:g} s step "
                       f"deadline (hung?); agent(s) {waiting} wait on it")

    def gather_controls(self, k: int) -> dict[int, float]:
        """Every live agent's u_i(k); lost agents get the policy's torque."""
        torques: dict[int, float] = {}
        waiting_since = time.monotonic()
        while True:
            # the exact check only once enough are in (an agent lost after its control counts
            # twice in the sum): not a list for every sample of every step
            if (len(torques) + len(self.lost) >= len(self.followers)
                    and all(i in torques or i in self.lost for i in self.followers)):
                break
            step_deadline = waiting_since + self.deadline
            vanishing = self.vanishing  # tokens gone, their loss to confirm: seldom any
            received = self.me.receive(timeout=self._wait_budget(step_deadline) if vanishing
                                       else max(0.0, step_deadline - time.monotonic()))
            if vanishing:
                self._confirm_losses()
            if received is None and time.monotonic() < step_deadline:
                continue  # woke up to confirm a loss, not at the deadline
            if received is None:
                missing = [i for i in self.followers if i not in torques and i not in self.lost]
                if not self.me.router_answers(PROBE_TIMEOUT_S):  # the bus, not a process, is silent
                    raise RunFault(silent_router(self.endpoint, k, self.deadline))
                self._check_leader(k, missing)
                self._late_agents(k, missing)
                waiting_since = time.monotonic()
                continue
            # a control first (five of the six samples of a step), then tokens, events, the leader
            i = self.control_key.get(received.key) if received.alive is None else None
            if i is None and self._note_background(received):
                continue
            if i is None or received.sender not in self.me.peers.get(self.agent_name[i], ()):
                self.me.reject(received.key, "not a control message of the agent owning this key")
                continue
            if i in self.lost:
                continue  # a lost agent that comes back (SIGCONT) is not listened to again
            message = control_message(received.payload)
            if message is None:  # from the agent itself (its nonce): it broke the contract
                self._contract_broken(i, k, f"its control {control_problem(received.payload)}")
            step = message["step"]
            if step != k:  # one control per step, of its plant's state's step: nothing else
                self._contract_broken(i, k, f"it sent a control for step {step}")
            torques.setdefault(i, message["u"])
            self.last_control_from = i
        for i in self.lost:
            torques[i] = self.last_torque[i] if self.policy == "hold" else 0.0
        return torques

    def _note_background(self, received: Received) -> bool:
        """A token, an event or the leader's state, whatever step is awaited; whether it was one."""
        if received.alive is not None:
            self._note_liveliness(received)
        elif received.key.startswith(self.event_prefix):
            self._check_agent_event(received)
        elif received.key == self.me.topics.leader_state:
            self._note_leader(received)
        else:
            return False
        return True

    def gather_device_states(self, due: int, outputs: dict[int, Any]) -> None:
        """Every device's state of step ``due`` into ``outputs`` (docs/WIRE.md §8); what else
        comes meanwhile (an agent's early control) is kept for `gather_controls`."""
        devices = self.devices
        waiting = set(devices.indices)
        kept: list[Received] = []
        step_deadline = time.monotonic() + self.deadline
        try:
            while waiting:
                received = self.me.receive(timeout=self._wait_budget(step_deadline),
                                           expect=self.me.topics.all_device_states)
                self._confirm_losses()
                if received is None and time.monotonic() < step_deadline:
                    continue
                if received is None:
                    if not self.me.router_answers(PROBE_TIMEOUT_S):
                        raise RunFault(silent_router(self.endpoint, due, self.deadline))
                    devices.silent(due, sorted(waiting))
                    continue
                if self._note_background(received):
                    continue
                if received.key in devices.state_key:
                    waiting.discard(devices.take(received, due, outputs))  # type: ignore[arg-type]
                else:
                    kept.append(received)
        finally:
            self.me.give_back(kept)

    def run(self) -> int:
        topics = self.me.topics
        me = self.me
        me.inbox.subscribe(topics.all_controls, hot=True)  # the first: the one waited on
        me.inbox.subscribe(topics.all_events)  # agents report their own numerical faults here
        me.inbox.subscribe(topics.leader_state, hot=True)  # only to tell a hung leader from hung agents
        self.devices.subscribe()
        me.watch_peers()
        self.handshake.subscribe(everyone=True)
        me.announce()
        plants: dict[int, Any] = {}
        code, k, h = 1, 0, self.scenario.h  # 1 unless the loop runs to its end
        diverged: Diverged | None = None
        # x_0(t_k) for the divergence check: the leader's own generator, stepped here as in
        # the leader process (deterministic: the same numbers, never waited for on the bus)
        leader, bounds = self.scenario.leader_generator(), self.scenario.divergence_bounds
        truth_per_plant = per_plant()  # the bench's alternative to the bundle
        started, stepping_from = time.perf_counter(), None
        # a plant's FMU call that hangs: the run ends at its deadline, said by this process
        usercode.set_info(say="orchestrator")
        start_watchdog()
        hook = on_hang(lambda line, call: self._end_on_hang(line, call, started))
        hook.__enter__()
        try:  # whatever happens from here on, everyone hears the end of the run
            plants = self.open_plants(self.scenario)
            self.wait_for_participants()
            me.event("info", "start", f"lockstep of {self.scenario.steps} steps", step=0, t=0.0)
            outputs = {i: plant.outputs() for i, plant in plants.items()}
            self.devices.started()
            self.gather_device_states(0, outputs)  # each device's state of step 0, said at go
            outputs = {i: outputs[i] for i in self.followers}  # in the followers' order
            state_keys = {i: topics.plant_state(i) for i in outputs}  # not formatted every step
            stepping_from = time.monotonic()
            for k in range(self.scenario.steps):
                t = k * h
                # before anything of step k is said, as `cosim reference` does
                check_states(k, t, outputs, (leader.q, leader.qd), bounds)
                if self.pacing and (late := self.pacing.wait_for(k)) is not None:
                    self._realtime_lost(k, late)
                step_started = time.perf_counter()
                me.outbox.put(topics.clock, encode({"step": k, "t": t}))
                forces: dict[int, float] = {}  # this step's truth values, for the bundle
                for i, out in outputs.items():
                    state, truth = plant_messages(k, t, out)
                    me.outbox.put(state_keys[i], encode(state))
                    if truth is not None and truth_per_plant:
                        me.outbox.put(topics.plant_truth(i), encode(truth))
                    elif truth is not None:
                        forces[i] = truth["f"]
                if forces:
                    me.outbox.put(topics.plant_truths, truth_bundle(k, t, forces))
                published = time.perf_counter()
                torques = self.gather_controls(k)
                gathered = time.perf_counter()
                self.devices.send(k, torques)  # the devices step while the FMUs here do
                for i, plant in plants.items():
                    outputs[i] = step_plant(i, plant, torques[i], k, h)
                for i in self.followers:
                    self.last_torque[i] = torques[i]
                self.gather_device_states(k + 1, outputs)
                leader.advance()
                stepped = time.perf_counter()
                self.step_times.add(stepped - step_started)
                if k > 0:  # step 0, the warm-up, is `warmup_step_ms` (orchestrator/run/pacing.py)
                    self.stalls.note(k, (published - step_started, gathered - published,
                                         stepped - gathered), self.last_control_from)
            k = self.scenario.steps
            code = 0
            self.stepping = (stepping_from, time.monotonic())
        except (RunFault, RealtimeLost, DeviceFault) as fault:
            if isinstance(fault, RealtimeLost):
                me.event("error", "realtime_lost", str(fault), step=k, t=k * h)
            print(f"cosim orchestrator: {fault}", file=sys.stderr)
            code = 1
        except Diverged as fault:  # an agent's NumericalFault included
            diverged, k = fault, fault.step
            me.event("error", "diverged", str(fault), step=k, t=fault.t)
            print(f"cosim orchestrator: {fault}", file=sys.stderr)
            code = EXIT_DIVERGED
        except PlantFault as fault:
            message = f"{fault} at step {k} (t = {k * h:g} s)"
            me.event("error", "numerical", message, step=k, t=k * h, agent=fault.node)
            print(f"cosim orchestrator: {message}", file=sys.stderr)
            code = 1
        finally:
            wall = time.perf_counter() - started
            if self.pacing is not None:
                self.pacing.stop()
            close_plants(plants)
            hook.__exit__(None, None, None)
            verdict = {"outcome": str(diverged), "diverged": diverged.record()} if diverged else {}
            me.event("info", END, "run over" if code == 0 else "run aborted", step=k, t=k * h,
                     ok=code == 0, steps=k, wall_time_s=wall, realtime=self.realtime_report(),
                     # the steps alone, from step 0: wall_time_s holds the plants' opening and
                     # the handshake too
                     stepping_s=None if stepping_from is None else time.monotonic() - stepping_from,
                     lost_agents=sorted(self.lost), on_agent_loss=self.policy,
                     step_time_us=percentiles_us(self.step_times), **verdict,
                     **self.devices.end_fields())
            me.publish_counts()
            me.close()
            if self.hosted_recorder is not None:
                self.hosted_recorder.finish(30.0)
            if self.router is not None:
                self.router.close()
        return code

    def _end_on_hang(self, line: str, call: usercode.Call, started: float) -> None:
        """The watchdog's, while the main thread is stuck in an FMU call: say the end of the run
        (error, end event, counts) so that every process ends by itself and the recording adds up."""
        k = max(call.step, 0)
        me = self.me
        me.event("error", "hung", line, step=k, t=k * self.scenario.h, agent=call.node)
        me.event("info", END, "run aborted", step=k, t=k * self.scenario.h, ok=False, steps=k,
                 wall_time_s=time.perf_counter() - started, realtime=None,
                 lost_agents=sorted(self.lost), on_agent_loss=self.policy, step_time_us=None)
        me.publish_counts()  # the watchdog then says the line and ends this process

    def realtime_report(self) -> dict[str, Any] | None:
        report = self.pacing.report(self.pacing.lateness.n) if self.pacing else None
        return None if report is None else {**report, "stalls": self.stalls.report()}

    def _realtime_lost(self, k: int, late: float) -> None:
        """Say when real time is first lost (the launcher prints it on the console)."""
        assert self.pacing is not None
        if self.pacing.overruns != 1:
            return
        what = ("the schedule moves on by the lost time (skip)" if self.pacing.policy == "skip"
                else "late steps run at once to catch up (warn)")
        message = (f"real time lost at step {k} (t = {k * self.scenario.h:g} s): it started "
                   f"{1e3 * late:.3g} ms late, more than the {1e3 * self.scenario.h:g} ms period; {what}")
        self.me.event("warning", "realtime_lost", message, step=k, t=k * self.scenario.h)
        print(f"orchestrator: {message}", file=sys.stderr)
