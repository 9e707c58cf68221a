"""The plants of a run: one FMU instance per follower, their messages, and their faults."""

from __future__ import annotations

from agents import usercode
from agents.divergence import Diverged
from orchestrator.bus.truths import truth_message
from orchestrator.scenario import Scenario
from plant_fmu.adapter import FMUError, PlantOutputs
from plant_fmu.errors import NonFiniteOutput
from plant_fmu.plant import Plant, open_plant


class PlantFault(Exception):
    """Follower i's FMU failed (NaN output, doStep error) under torque u."""

    def __init__(self, node: int, torque: float, cause: FMUError) -> None:
        likely = ("likely cause: the sampled loop is unstable (gains too high for the control period)"
                  if abs(torque) > 1e6 or "finite" in str(cause) or "nan" in str(cause).lower()
                  else "likely cause: the plant model")
        super().__init__(f"plant of agent {node} failed under u = {torque:g}: {cause}; {likely}")
        self.node = node


def open_plants(scenario: Scenario, only: list[int] | None = None) -> dict[int, Plant]:
    """One plant per follower (or per follower of ``only``): an FMU instance through the swap-in
    adapter, or an SSP system of several FMUs stepped by its own master (plant_fmu.plant)."""
    plants: dict[int, Plant] = {}
    try:
        for i in scenario.followers if only is None else only:
            config = scenario.plant(i)
            usercode.enter(usercode.PLANT, i, usercode.INSTANTIATE, usercode.BEFORE_START)
            plants[i] = open_plant(
                config.fmu, config.mapping, config.parameters, config.structural_parameters,
                config.solver, config.algorithm, instance_name=f"plant{i}",
            )
            usercode.leave()
    except BaseException:
        usercode.leave()
        close_plants(plants)
        raise
    return plants


def open_local_plants(scenario: Scenario) -> dict[int, Plant]:
    """The plants the orchestrator steps itself: all but those a device serves (plants.N.device)."""
    return open_plants(scenario, [i for i in scenario.followers if i not in scenario.devices])


def close_plants(plants: dict[int, Plant]) -> None:
    """Terminate and free every plant, each call of the FMU timed (agents/usercode.py)."""
    for i, plant in plants.items():
        usercode.enter(usercode.PLANT, i, usercode.RELEASE, usercode.AFTER_RUN)
        try:
            plant.close()
        finally:
            usercode.leave()


def plant_names(scenario: Scenario) -> dict[str, str]:
    """Each follower's FMU file name, for the lines that name a plant (agents/usercode.py)."""
    return {str(i): scenario.plant(i).fmu.name for i in scenario.followers}


def plant_messages(k: int, t: float, out: PlantOutputs) -> tuple[dict, dict | None]:
    """The state and truth messages of one plant at step k (no truth if the FMU has none)."""
    truth = None if out.f is None else truth_message(k, t, out.f)
    return {"step": k, "t": t, "q": out.q, "qd": out.qd}, truth


def step_plant(i: int, plant: Plant, torque: float, k: int, h: float) -> PlantOutputs:
    """Step k's zero-order hold of follower i's plant: x_i(t_k + h).

    An output that is NaN or inf is the state x_i(t_{k+1}) not being finite, so the run
    diverged at step k + 1, as `agents.divergence.check_states` would say of it there (in
    `cosim reference` and the lockstep alike); any other failure of the FMU is a PlantFault.
    """
    calls = usercode.WORDS
    calls[0] = usercode.word(usercode.PLANT, i, usercode.DO_STEP, k)  # timed (agents/usercode.py)
    try:
        return plant.do_step(torque, h)
    except NonFiniteOutput as exc:
        raise Diverged(k + 1, (k + 1) * h, f"follower {i}'s plant output is not finite under "
                                           f"u = {torque:g} ({exc})") from None
    except FMUError as exc:
        raise PlantFault(i, torque, exc) from None
    finally:
        calls[0] = 0
