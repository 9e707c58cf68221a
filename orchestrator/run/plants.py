"""The plants of a run: one FMU instance per follower, their messages, and their faults."""

from __future__ import annotations

from orchestrator.bus.truths import truth_message
from orchestrator.scenario import Scenario
from plant_fmu.adapter import FMUError, PlantFMU, PlantOutputs


class PlantFault(Exception):
    """Follower i's FMU failed (NaN output, doStep error) under torque u."""

    def __init__(self, node: int, torque: float, cause: FMUError) -> None:
        likely = ("likely cause: the sampled loop is unstable (gains too high for the control period)"
                  if abs(torque) > 1e6 or "finite" in str(cause) or "nan" in str(cause).lower()
                  else "likely cause: the plant model")
        super().__init__(f"plant of agent {node} failed under u = {torque:g}: {cause}; {likely}")
        self.node = node


def open_plants(scenario: Scenario) -> dict[int, PlantFMU]:
    """One FMU instance per follower, through the swap-in adapter."""
    plants: dict[int, PlantFMU] = {}
    try:
        for i in scenario.followers:
            config = scenario.plant(i)
            plants[i] = PlantFMU(
                config.fmu, config.mapping, config.parameters, config.structural_parameters,
                solver=config.solver, instance_name=f"plant{i}",
            )
    except BaseException:
        for plant in plants.values():
            plant.close()
        raise
    return plants


def plant_messages(k: int, t: float, out: PlantOutputs) -> tuple[dict, dict | None]:
    """The state and truth messages of one plant at step k (no truth if the FMU has none)."""
    truth = None if out.f is None else truth_message(k, t, out.f)
    return {"step": k, "t": t, "q": out.q, "qd": out.qd}, truth
