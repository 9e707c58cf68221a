"""Checks that need more than the scenario file: the FMUs it names."""

from __future__ import annotations

import sys

from orchestrator.errors import ScenarioError
from orchestrator.scenario.model import Scenario
from plant_fmu.adapter import FMUError
from plant_fmu.plant import check_plant


def check_plants(scenario: Scenario) -> None:
    """Every follower's FMU, its map and every value it is given, as the adapter will use them.

    The one checking path of plants: ``plant_fmu.validate.plan_fmu``, which the
    adapter runs again in the process that opens the FMU.
    """
    checked: set[str] = set()
    for i in scenario.followers:
        config = scenario.plant(i)
        key = repr((str(config.fmu), config.mapping, config.parameters,
                    config.structural_parameters, config.solver, config.algorithm))
        if key in checked:
            continue
        checked.add(key)
        try:
            warnings = check_plant(config.fmu, config.mapping, config.parameters,
                                   config.structural_parameters, config.solver, config.algorithm)
        except FMUError as exc:
            raise ScenarioError(f"{scenario.source}: plants.{i}: {exc}") from None
        for warning in warnings:
            print(f"cosim: warning: {scenario.source}: plants.{i}: {warning}", file=sys.stderr)
