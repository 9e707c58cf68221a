"""`cosim orchestrator`: the lockstep master. It owns the FMUs and the clock.

Step k (DESIGN.md): publish the clock tick and each plant's measured state at
t_k, wait until every agent's control for step k has arrived, then step every
FMU over [t_k, t_k + h] with those torques held. Waiting blocks on the inbox
with the step deadline as timeout; an agent whose liveliness token vanishes
or that misses the deadline is a fault, handled by `on_agent_loss`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

from orchestrator.participant import END, Participant
from orchestrator.reference import open_plants, plant_messages
from orchestrator.trace import encode
from orchestrator.wire import control_message
from plant_fmu.adapter import FMUError

STARTUP_TIMEOUT_S = 60.0


class RunFault(Exception):
    """A fault that ends the run; the message is the one line a user sees."""


@dataclass
class Pacing:
    """--realtime: start step k at wall time t_start + k h, and measure how late each start is."""

    h: float
    start: float = 0.0
    lateness: list[float] = field(default_factory=list)

    def wait_for(self, k: int) -> None:
        if k == 0:
            self.start = time.perf_counter()
        target = self.start + k * self.h
        now = time.perf_counter()
        if target > now:
            time.sleep(target - now)
            now = time.perf_counter()
        self.lateness.append(max(0.0, now - target))


class Orchestrator:
    def __init__(self, scenario: Any, run_id: str, endpoint: str, realtime: bool = False) -> None:
        self.scenario = scenario
        self.me = Participant("orchestrator", run_id, endpoint)
        self.followers = scenario.followers
        self.policy = scenario.data["simulation"]["on_agent_loss"]
        self.deadline = float(scenario.data["simulation"]["step_deadline"])
        self.pacing = Pacing(scenario.h) if realtime else None
        self.control_key = {self.me.topics.agent_control(i): i for i in self.followers}
        self.alive: set[str] = set()
        self.lost: set[int] = set()
        self.early: dict[int, dict[int, float]] = {}  # step -> agent -> u, for controls ahead of time
        self.last_torque = {i: 0.0 for i in self.followers}

    def expected_participants(self) -> set[str]:
        return {"recorder", "leader", *(f"agent-{i}" for i in self.followers)}

    def _note_liveliness(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        if alive:
            self.alive.add(name)
        else:
            self.alive.discard(name)
            if name.startswith("agent-"):
                self._agent_lost(int(name.split("-")[1]), "its liveliness token vanished (process gone)")
            elif name in ("leader", "recorder"):
                raise RunFault(f"the {name} process vanished")

    def _agent_lost(self, i: int, why: str, step: int | None = None) -> None:
        if i in self.lost:
            return
        message = f"agent {i} lost: {why}"
        self.me.event("error", "agent_lost", message, step=step, agent=i, policy=self.policy)
        if self.policy == "abort":
            raise RunFault(message)
        self.lost.add(i)
        print(f"orchestrator: {message}; policy {self.policy}: continuing", file=sys.stderr)

    def wait_for_participants(self) -> None:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not self.expected_participants() <= self.alive:
            received = self.me.inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            if received is None:
                missing = ", ".join(sorted(self.expected_participants() - self.alive))
                raise RunFault(f"startup: no sign of {missing} after {STARTUP_TIMEOUT_S:g} s")
            if received.alive is not None:
                self._note_liveliness(received.key, received.alive)

    def gather_controls(self, k: int) -> dict[int, float]:
        """Every live agent's u_i(k); lost agents get the policy's torque."""
        torques = self.early.pop(k, {})
        waiting_since = time.monotonic()
        while True:
            missing = [i for i in self.followers if i not in torques and i not in self.lost]
            if not missing:
                break
            timeout = self.deadline - (time.monotonic() - waiting_since)
            received = self.me.inbox.get(timeout=max(0.0, timeout))
            if received is None:
                for i in missing:
                    self._agent_lost(i, f"no control for step {k} within the "
                                        f"{self.deadline:g} s step deadline (hung?)", step=k)
                continue
            if received.alive is not None:
                self._note_liveliness(received.key, received.alive)
                continue
            i = self.control_key.get(received.key)
            message = control_message(received.payload)
            if i is None or message is None:
                self.me.reject(received.key, "not a control message")
                continue
            step = message["step"]
            if step == k:
                torques[i] = message["u"]
            elif step > k:
                self.early.setdefault(step, {})[i] = message["u"]
            else:
                self.me.reject(received.key, f"stale control for step {step} at step {k}")
        for i in self.lost:
            torques[i] = self.last_torque[i] if self.policy == "hold" else 0.0
        return torques

    def run(self) -> int:
        topics = self.me.topics
        me = self.me
        me.inbox.subscribe(f"{topics.prefix}/agent/*/control")
        me.inbox.watch_liveliness(f"cosim-alive/{topics.run_id}/*")
        plants = open_plants(self.scenario)
        me.announce()
        code, k, h = 0, 0, self.scenario.h
        started = time.perf_counter()
        try:
            self.wait_for_participants()
            me.event("info", "start", f"lockstep of {self.scenario.steps} steps", step=0, t=0.0)
            outputs = {i: plant.outputs() for i, plant in plants.items()}
            for k in range(self.scenario.steps):
                t = k * h
                if self.pacing:
                    self.pacing.wait_for(k)
                me.outbox.put(topics.clock, encode({"step": k, "t": t}))
                for i, out in outputs.items():
                    state, truth = plant_messages(k, t, out)
                    me.outbox.put(topics.plant_state(i), encode(state))
                    if truth is not None:
                        me.outbox.put(topics.plant_truth(i), encode(truth))
                torques = self.gather_controls(k)
                for i, plant in plants.items():
                    outputs[i] = plant.do_step(torques[i], h)
                    self.last_torque[i] = torques[i]
            k = self.scenario.steps
        except RunFault as fault:
            print(f"cosim orchestrator: {fault}", file=sys.stderr)
            code = 1
        except FMUError as fault:
            message = f"plant FMU failed at step {k}: {fault}"
            me.event("error", "numerical", message, step=k, t=k * h)
            print(f"cosim orchestrator: {message}", file=sys.stderr)
            code = 1
        finally:
            wall = time.perf_counter() - started
            for plant in plants.values():
                plant.close()
            me.event("info", END, "run over" if code == 0 else "run aborted", step=k, t=k * h,
                     ok=code == 0, steps=k, wall_time_s=wall, realtime=self._realtime_report())
            me.publish_counts()
            me.close()
        return code

    def _realtime_report(self) -> dict[str, float] | None:
        if not self.pacing or not self.pacing.lateness:
            return None
        lateness = sorted(self.pacing.lateness)
        n = len(lateness)
        h = self.scenario.h
        wall = self.pacing.start and (time.perf_counter() - self.pacing.start)
        return {
            "rtf": (n * h) / wall if wall else None,
            "deadline_misses": sum(1 for x in lateness if x > h),
            "lateness_p50_ms": 1e3 * lateness[n // 2],
            "lateness_p99_ms": 1e3 * lateness[min(n - 1, int(0.99 * n))],
            "lateness_max_ms": 1e3 * lateness[-1],
        }
