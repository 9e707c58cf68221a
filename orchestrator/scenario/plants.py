"""Checks that need more than the scenario file: the FMUs it names."""

from __future__ import annotations

from orchestrator.errors import ScenarioError
from orchestrator.scenario.model import Scenario
from plant_fmu.adapter import FMUError, check_fmu


def check_plants(scenario: Scenario) -> None:
    """Every follower's FMU exists, is co-simulation and has the mapped variables."""
    checked: set[tuple] = set()
    for i in scenario.followers:
        config = scenario.plant(i)
        key = (str(config.fmu), tuple(sorted(config.mapping.items())),
               tuple(sorted(config.parameters)), tuple(sorted(config.structural_parameters)))
        if key in checked:
            continue
        checked.add(key)
        try:
            check_fmu(config.fmu, config.mapping, config.parameters, config.structural_parameters)
        except FMUError as exc:
            raise ScenarioError(f"{scenario.source}: plants.{i}: {exc}") from None
