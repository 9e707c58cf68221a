"""The orchestrator's side of the plants a device serves (plants.N.device, docs/WIRE.md §8).

At each step k the orchestrator puts plant i's torque on ``plant/<i>/torque`` and waits for
the device's state of step k + 1 on ``device/<i>/state``, as it would step an FMU of its own.
Each answer's latency (wall time from the torque put to the state taken) goes on
``plant/<i>/latency``, with the device's deadline and whether it missed it: every missed
deadline is in the trace, the first is said as a warning, and the run goes on. A device that
says nothing within the step deadline, says a state of another step, or breaks the message's
schema ends the run, named in one line (`DeviceFault`).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from agents.divergence import Diverged
from orchestrator.bus.codec import decode, encode
from orchestrator.bus.mailbox import Received
from orchestrator.bus.participant import Participant
from orchestrator.run.pacing import percentiles_us
from orchestrator.run.timing import DurationHistogram
from orchestrator.scenario import Scenario
from plant_fmu.adapter import PlantOutputs

MISSED_LISTED = 100  # the end event lists the steps of this many first missed deadlines


class DeviceFault(Exception):
    """A device that is silent or wrong: the message is the one line a user sees."""


def device_name(i: int) -> str:
    return f"plant-{i}"


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class Devices:
    """The device-served plants of a run, as the orchestrator sees them."""

    def __init__(self, me: Participant, scenario: Scenario) -> None:
        self.me = me
        self.h = scenario.h
        self.indices = scenario.devices
        self.deadline = {i: scenario.device_deadline(i) for i in self.indices}
        self.step_deadline = scenario.simulation.step_deadline
        self.state_key = {me.topics.device_state(i): i for i in self.indices}
        self.latency = {i: DurationHistogram() for i in self.indices}
        self.missed: dict[int, list[int]] = {i: [] for i in self.indices}  # steps, the first ones
        self.n_missed = {i: 0 for i in self.indices}
        self.sent_at: dict[int, float] = {}
        self.fault: str | None = None

    def names(self) -> set[str]:
        return {device_name(i) for i in self.indices}

    def subscribe(self) -> None:
        if self.indices:
            self.me.inbox.subscribe(self.me.topics.all_device_states, hot=True)

    def started(self) -> None:
        """The orchestrator said go: each device now puts its state of step 0."""
        now = time.perf_counter()
        self.sent_at = dict.fromkeys(self.indices, now)

    def send(self, k: int, torques: dict[int, float]) -> None:
        """Step k's torque to every device, before the orchestrator steps its own plants."""
        t = k * self.h
        for i in self.indices:
            self.me.outbox.put(self.me.topics.plant_torque(i),
                               encode({"step": k, "t": t, "u": torques[i], "h": self.h}))
            self.sent_at[i] = time.perf_counter()

    def take(self, received: Received, due: int, outputs: dict[int, PlantOutputs]) -> int | None:
        """File a device's state (a key of `state_key`) into ``outputs``: the plant it is of, or
        None if it was rejected. ``due``: the step whose state is awaited (k + 1 after step k's
        torque, 0 at the start)."""
        i = self.state_key[received.key]
        arrived = time.perf_counter()
        name = device_name(i)
        if not self.me.sent_by(received, name):
            self.me.reject(received.key, f"not a state of {name}")
            return None
        message = decode(received.payload)
        self._check(i, message, due)
        assert message is not None
        q, qd, f = message.get("q"), message.get("qd"), message.get("f")
        if q is None or qd is None or not math.isfinite(q) or not math.isfinite(qd):
            raise Diverged(due, due * self.h, f"follower {i}'s plant output is not finite (its "
                                              f"device {name} said q = {q}, qd = {qd})")
        outputs[i] = PlantOutputs(q=q, qd=qd, f=f)
        if due > 0:
            self._note_latency(i, due - 1, arrived - self.sent_at[i])
        return i

    def _check(self, i: int, message: dict[str, Any] | None, due: int) -> None:
        name = device_name(i)
        if message is None:
            self._fail(f"{name} sent a state that is not a JSON object, for step {due} "
                       "(docs/WIRE.md §8)")
        assert message is not None
        step = message.get("step")
        if not isinstance(step, int) or isinstance(step, bool):
            self._fail(f"{name} sent a state without an integer step, for step {due} "
                       "(device_state.schema.json)")
        if step != due:
            self._fail(f"{name} sent the state of step {step} while step {due}'s was due")
        for field in ("t", "q", "qd"):  # q and qd may be null: not finite (docs/WIRE.md §1)
            value = message.get(field)
            if not (_number(value) or (field != "t" and field in message and value is None)):
                self._fail(f"{name} sent a state of step {due} whose {field} is "
                           f"{'absent' if field not in message else repr(value)}, not a number "
                           "(device_state.schema.json)")
        if "f" in message and not _number(message["f"]):
            self._fail(f"{name} sent a state of step {due} whose f is {message['f']!r}, not a "
                       "number (device_state.schema.json)")

    def _fail(self, line: str) -> None:
        self.fault = line
        raise DeviceFault(line)

    def _note_latency(self, i: int, k: int, latency: float) -> None:
        """Step k's answer of plant i's device: recorded, and a missed deadline counted."""
        self.latency[i].add(latency)
        deadline = self.deadline[i]
        missed = latency > deadline
        self.me.outbox.put(self.me.topics.device_latency(i), encode(
            {"step": k, "latency_s": latency, "deadline_s": deadline, "missed": missed}))
        if not missed:
            return
        self.n_missed[i] += 1
        if len(self.missed[i]) < MISSED_LISTED:
            self.missed[i].append(k)
        if self.n_missed[i] == 1:
            message = (f"{device_name(i)} missed its {1e3 * deadline:g} ms deadline at step {k} "
                       f"(answered in {1e3 * latency:.3g} ms); every miss is recorded on "
                       f"plant/{i}/latency, the run goes on")
            self.me.event("warning", "device_late", message, step=k, t=k * self.h, plant=i)
            print(f"orchestrator: {message}", file=sys.stderr)

    def silent(self, due: int, waiting: list[int]) -> None:
        names = ", ".join(device_name(i) for i in waiting)
        self._fail(f"{names} sent no state for step {due} within the {self.step_deadline:g} s "
                   "step deadline (silent, or hung?)")

    def report(self) -> list[dict[str, Any]] | None:
        """Each device's latency percentiles [µs] and missed deadlines, for the end event (a list
        of records: the trace contract's form of a map)."""
        if not self.indices:
            return None
        records = []
        for i in self.indices:
            record = {"plant": i, "name": device_name(i), "deadline_s": self.deadline[i],
                      "missed": self.n_missed[i], "missed_steps": self.missed[i]}
            if (latency := percentiles_us(self.latency[i])) is not None:  # absent, never null
                record["latency_us"] = latency
            records.append(record)
        return records

    def end_fields(self) -> dict[str, Any]:
        """The end event's fields of the devices (none without a device)."""
        report = self.report()
        fault = {"device_fault": self.fault} if self.fault else {}
        return {} if report is None else {"devices": report, **fault}
