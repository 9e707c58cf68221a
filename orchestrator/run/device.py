"""`cosim device --plant N`: one follower's plant served from its FMU as a device of its own.

A stand-in rig (docs/WIRE.md §8): its own process, its own clock, the same wire a real arm's
driver would speak. It says its state of step 0 when the orchestrator says go, then answers
each torque of step k (held over [t_k, t_k + h]) with its state of step k + 1. With
``--realtime`` it publishes that state no earlier than its own clock reaches (k + 1)·h after
go, as an arm's state exists only once its time has come; without, as soon as its FMU has
stepped.
"""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING, Any

from agents import usercode
from agents.divergence import Diverged
from orchestrator.bus.codec import decode, encode
from orchestrator.bus.handshake import Handshake
from orchestrator.bus.participant import Participant
from orchestrator.errors import EXIT_PEER_LOST, UsageError
from orchestrator.run.plants import PlantFault, close_plants, open_plants, plant_names, step_plant
from orchestrator.run.supervision import start_watchdog
from plant_fmu.adapter import PlantOutputs

if TYPE_CHECKING:
    from orchestrator.scenario import Scenario


def state_message(k: int, h: float, out: PlantOutputs | None) -> dict[str, Any]:
    """The device's state of step k (docs/WIRE.md §8): q and qd null when not finite."""
    if out is None:  # the plant's output was not finite: the orchestrator says the run diverged
        return {"step": k, "t": k * h, "q": math.nan, "qd": math.nan}  # NaN is written as null
    message: dict[str, Any] = {"step": k, "t": k * h, "q": out.q, "qd": out.qd}
    if out.f is not None:
        message["f"] = out.f
    return message


def torque_of(payload: bytes, k: int) -> float | None:
    """The torque of a plant_torque message of step k, else None."""
    message = decode(payload)
    if message is None or message.get("step") != k:
        return None
    u = message.get("u")
    return u if isinstance(u, int | float) and not isinstance(u, bool) else None


def run_device(scenario: Scenario, i: int, run_id: str, endpoint: str, realtime: bool = False) -> int:
    if i not in scenario.followers:
        raise UsageError(f"--plant {i}: the scenario's followers are 1..{len(scenario.followers)}")
    name, h = f"plant-{i}", scenario.h
    usercode.set_info(say=name, plants=plant_names(scenario), h=h)
    start_watchdog()  # a hung FMU call ends this process with its line (agents/usercode.py)
    plant = open_plants(scenario, [i])[i]
    me = Participant(name, run_id, endpoint)
    topics = me.topics
    code, k = 0, 0
    try:
        me.inbox.subscribe(topics.plant_torque(i), hot=True)
        me.inbox.subscribe(topics.end)
        me.watch_peers()
        handshake = Handshake(me, {"orchestrator"}, scenario.leaves)
        handshake.subscribe()
        me.announce()
        handshake.until_go()
        epoch = time.monotonic()  # the device's own clock: t = 0 at go
        # go, or the orchestrator's start event that follows it: on another subscription, it
        # may come first (then until_go returns without go, and the hellos are no longer heard)
        started = handshake.go
        if started:
            me.outbox.put(topics.device_state(i), encode(state_message(0, h, plant.outputs())))
        while True:
            received = me.receive(timeout=5.0)
            if received is None:
                if me.orchestrator_never_came():
                    print(f"{name}: no orchestrator appeared; exiting", file=sys.stderr)
                    code = EXIT_PEER_LOST
                    break
                continue
            if received.alive is not None:
                if me.track(received) == "orchestrator" and received.alive is False:
                    if me.end_after_loss() is None:
                        print(f"{name}: the orchestrator vanished; exiting", file=sys.stderr)
                        code = EXIT_PEER_LOST
                    break
                continue
            if not me.sent_by(received, "orchestrator"):
                me.reject(received.key, "not sent by the orchestrator")
                continue
            if received.key == topics.end:
                if me.is_end(received):
                    break
                if not started and (decode(received.payload) or {}).get("kind") == "start":
                    started, epoch = True, time.monotonic()
                    me.outbox.put(topics.device_state(i), encode(state_message(0, h, plant.outputs())))
                continue
            u = torque_of(received.payload, k)
            if u is None:
                me.reject(received.key, f"not the torque of step {k}")
                continue
            out: PlantOutputs | None
            try:
                out = step_plant(i, plant, u, k, h)
            except Diverged:
                out = None
            if realtime and (wait := epoch + (k + 1) * h - time.monotonic()) > 0:
                time.sleep(wait)  # x_i(t_{k+1}) is there once the device's clock reaches t_{k+1}
            me.outbox.put(topics.device_state(i), encode(state_message(k + 1, h, out)))
            k += 1
    except PlantFault as fault:
        message = f"{fault} at step {k} (t = {k * h:g} s)"
        me.event("error", "numerical", message, step=k, t=k * h, agent=i)
        print(f"cosim device: {message}", file=sys.stderr)
        code = 1
    finally:
        close_plants({i: plant})
        me.publish_counts()
        me.close()
    return code
