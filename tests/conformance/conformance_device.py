"""A device written from docs/WIRE.md alone: plain zenoh-python, the wire's JSON Schemas, and
fmpy to step the plant's FMU as a stand-in rig would.

It imports nothing of the project (tests/conformance/ruff.toml enforces it): it is the proof
that the spec is enough to serve a plant (WIRE.md §8). Run it as plant-<i>, in place of
`cosim device`:

    python tests/conformance/conformance_device.py --endpoint tcp/127.0.0.1:7447 --run-id r1 \\
        --plant 2 --password-file creds/plant-2.password --schemas orchestrator/bus/wire \\
        --fmu build/fmus/fmi2/Pendulum.fmu

What it does, in the order of WIRE.md §8.4 (and §4, the lifecycle):
1. log in as `plant-<i>` (Zenoh usrpwd) as a client of the router;
2. subscribe to its torque key and the orchestrator's events, watch the liveliness tokens,
   subscribe to the orchestrator's hellos, then declare its own token with a fresh nonce;
3. adopt the orchestrator's scenario from its hello (h, the plant's parameters and map), say
   hello every 50 ms with that digest until the orchestrator says go;
4. at go, put its state of step 0; at each torque of step k, step the FMU over [t_k, t_k + h]
   (§8.4: `doStep(t, h)`, t a running sum) and put its state of step k + 1;
5. at the end event, publish its counts and wait for the recorder's receipt.
Every message it sends is checked against its schema first. ``--late-at K --late-s S``,
``--silent-at K`` and ``--wrong-step-at K`` make it answer step K late, never again from step K
on, or with another step's state: the tests' way of checking what the orchestrator says of
such a device (WIRE.md §8.5).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from wire_kit import (  # beside this file, written from WIRE.md §1-§4 too
    Ended,
    Schemas,
    WireClient,
)

# ------------------------------------------------------------ the plant (WIRE.md §8.4)

def plant_settings(scenario: dict[str, Any], i: int) -> tuple[dict[str, Any], dict[str, str]]:
    """Plant i's parameters (plants.default's, overlaid by plants.<i>'s, key by key) and its
    map (plants.<i>.map whole if given, else plants.default.map), from the scenario's keys."""
    parameters: dict[str, Any] = {}
    for section in ("default", str(i)):
        prefix = f"plants.{section}.parameters."
        parameters |= {k.removeprefix(prefix): v for k, v in scenario.items() if k.startswith(prefix)}
    mapping: dict[str, str] = {}
    for section in (str(i), "default"):
        prefix = f"plants.{section}.map."
        mapping = {k.removeprefix(prefix): v for k, v in scenario.items() if k.startswith(prefix)}
        if mapping:
            break
    if any(not isinstance(name, str) for name in mapping.values()):
        raise SystemExit("conformance device: a scaled map entry is not written here")
    return parameters, mapping


class Plant:
    """An FMI 2.0 co-simulation FMU, called as WIRE.md §8.4 says."""

    def __init__(self, fmu: Path, parameters: dict[str, Any], mapping: dict[str, str], i: int) -> None:
        description = read_model_description(str(fmu))
        self.variables = {v.name: v for v in description.modelVariables}
        self.fmu = FMU2Slave(guid=description.guid, unzipDirectory=extract(str(fmu)),
                             modelIdentifier=description.coSimulation.modelIdentifier,
                             instanceName=f"plant{i}")
        self.fmu.instantiate()
        for name, value in parameters.items():
            variable = self.variables[name]
            setter = {"Real": self.fmu.setReal, "Boolean": self.fmu.setBoolean}.get(
                variable.type, self.fmu.setInteger)
            setter([variable.valueReference], [value])
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.u = self.variables[mapping["torque"]].valueReference
        self.outputs = [self.variables[mapping[role]].valueReference
                        for role in ("position", "velocity", "truth") if role in mapping]
        self.t = 0.0

    def state(self) -> list[float]:
        """q, qd and, if the map has it, f."""
        return self.fmu.getReal(self.outputs)

    def step(self, u: float, h: float) -> list[float]:
        self.fmu.setReal([self.u], [u])
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t = self.t + h  # a running sum, as the orchestrator's own plants keep it
        return self.state()

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


# ------------------------------------------------------------------- the wire

class Device(WireClient):
    def __init__(self, args: argparse.Namespace, password: str, schemas: Schemas) -> None:
        self.args = args
        self.i = args.plant
        self.name = f"plant-{self.i}"
        super().__init__(args.endpoint, args.run_id, self.name, password, schemas)

    def run(self) -> int:
        subscribers = [
            self.session.declare_subscriber(self.key(f"plant/{self.i}/torque"), self._on_sample),
            self.session.declare_subscriber(self.key("events/orchestrator"), self._on_sample),
            self.session.liveliness().declare_subscriber(f"cosim-alive/{self.run_id}/**",
                                                         self._on_token, history=True),
            self.session.declare_subscriber(f"cosim-hello/{self.run_id}/orchestrator", self._on_sample),
        ]
        token = self.session.liveliness().declare_token(
            f"cosim-alive/{self.run_id}/{self.name}/{self.nonce}")
        plant = None
        try:
            try:
                scenario = self.handshake(start_ends_it=True)
            except Ended as ended:
                print(f"conformance device: {ended}; exiting", file=sys.stderr)
                return ended.code
            parameters, mapping = plant_settings(scenario, self.i)
            plant = Plant(self.args.fmu, parameters, mapping, self.i)
            code = self.serve(plant, scenario["simulation.step"])
            self.send_counts()
            return code
        finally:
            if plant is not None:
                plant.close()
            token.undeclare()
            for subscriber in subscribers:
                subscriber.undeclare()
            self.session.close()

    def state(self, k: int, h: float, values: list[float]) -> dict[str, Any]:
        """WIRE.md §8.3: the state of step k, f if the plant has one."""
        message = {"step": k, "t": k * h, "q": values[0], "qd": values[1]}
        if len(values) > 2:
            message["f"] = values[2]
        return message

    def serve(self, plant: Plant, h: float) -> int:
        """WIRE.md §8.4: the state of step 0 at go, then one state per torque."""
        state_key = self.key(f"device/{self.i}/state")
        self.put(state_key, "device_state", self.state(0, h, plant.state()))
        k = 0
        while True:
            item = self.take()
            if item is None:
                return 3  # the orchestrator vanished without an end (WIRE.md §4.4)
            kind, key, payload, sender = item
            if kind != "data":
                continue
            if not self.from_orchestrator(sender):
                continue
            message = json.loads(payload)
            if key == self.key("events/orchestrator"):
                if message.get("kind") == "end":
                    return 0
                continue
            if key != self.key(f"plant/{self.i}/torque") or message.get("step") != k:
                continue
            self.schemas.check("plant_torque", message)
            values = plant.step(message["u"], h)
            if self.args.silent_at is not None and k >= self.args.silent_at:
                k += 1
                continue  # a device gone silent: its session and token stay
            if k == self.args.late_at:
                time.sleep(self.args.late_s)
            said = k + 2 if k == self.args.wrong_step_at else k + 1  # a step it was not asked
            self.put(state_key, "device_state", self.state(said, h, values))
            k += 1



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--plant", type=int, required=True, help="the follower i it serves")
    parser.add_argument("--password-file", type=Path, required=True)
    parser.add_argument("--schemas", type=Path, required=True)
    parser.add_argument("--fmu", type=Path, required=True, help="the plant's FMU (FMI 2.0 CS)")
    parser.add_argument("--late-at", type=int, default=None, metavar="K",
                        help="answer the torque of step K late (tests)")
    parser.add_argument("--late-s", type=float, default=0.0, help="by this many seconds")
    parser.add_argument("--silent-at", type=int, default=None, metavar="K",
                        help="answer no torque from step K on (tests)")
    parser.add_argument("--wrong-step-at", type=int, default=None, metavar="K",
                        help="answer the torque of step K with the state of step K + 2 (tests)")
    args = parser.parse_args()
    password = args.password_file.read_text().strip()
    return Device(args, password, Schemas(args.schemas)).run()


if __name__ == "__main__":
    sys.exit(main())
