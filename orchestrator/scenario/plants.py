"""Checks that need more than the scenario file: the FMUs it names."""

from __future__ import annotations

import sys

from agents import usercode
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
    usercode.set_info(protocol=scenario.control.protocol, h=scenario.h,  # for the lines that name one
                      plants={str(i): scenario.plant(i).fmu.name for i in scenario.followers})
    for i in scenario.followers:
        config = scenario.plant(i)
        key = repr((str(config.fmu), config.mapping, config.parameters,
                    config.structural_parameters, config.solver, config.algorithm))
        if key in checked:
            continue
        checked.add(key)
        usercode.enter(usercode.PLANT, i, usercode.INSTANTIATE, usercode.BEFORE_START)  # timed
        try:
            warnings = check_plant(config.fmu, config.mapping, config.parameters,
                                   config.structural_parameters, config.solver, config.algorithm)
        except FMUError as exc:
            raise ScenarioError(f"{scenario.source}: plants.{i}: {exc}") from None
        finally:
            usercode.leave()
        for warning in warnings:
            print(f"cosim: warning: {scenario.source}: plants.{i}: {warning}", file=sys.stderr)
