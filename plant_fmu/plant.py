"""A follower's plant from what a scenario names: one FMU, or an SSP system of several.

The one place that tells the two apart (by the file's suffix, `.ssp` or `.ssd`), so the
run, the reference, the sampling check and `cosim validate` open and check a plant alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from plant_fmu.adapter import PlantFMU
from plant_fmu.errors import FMUError
from plant_fmu.ssp.description import is_system
from plant_fmu.ssp.master import SystemPlant
from plant_fmu.ssp.system import plan_system
from plant_fmu.validate import check_fmu, read_description

Plant = PlantFMU | SystemPlant


def open_plant(fmu: str | Path, mapping: dict[str, Any], parameters: dict[str, Any],
               structural_parameters: dict[str, Any], solver: dict[str, Any],
               algorithm: str = "gauss-seidel", instance_name: str = "plant") -> Plant:
    """The plant, instantiated and initialized."""
    if is_system(fmu):
        if structural_parameters:
            raise FMUError(f"{fmu}: structural_parameters are for one FMU; an SSP system's "
                           f"components take parameters as \"component.name\"")
        return SystemPlant(fmu, mapping, parameters, algorithm=algorithm, solver=solver,
                           instance_name=instance_name)
    return PlantFMU(fmu, mapping, parameters, structural_parameters, solver=solver,
                    instance_name=instance_name)


def check_plant(fmu: str | Path, mapping: dict[str, Any], parameters: dict[str, Any],
                structural_parameters: dict[str, Any], solver: dict[str, Any],
                algorithm: str = "gauss-seidel") -> list[str]:
    """Every check of `open_plant`, nothing instantiated; returns the warnings (an SSP's
    parameter names that no component has). Raises FMUError, one line, on anything wrong."""
    if is_system(fmu):
        if structural_parameters:
            raise FMUError(f"{fmu}: structural_parameters are for one FMU; an SSP system's "
                           f"components take parameters as \"component.name\"")
        return plan_system(fmu, mapping, parameters, algorithm=algorithm, solver=solver).warnings
    check_fmu(fmu, mapping, parameters, structural_parameters, solver)
    return []


LENGTH = "l"  # the variable a pendulum arm's link length goes by (plant_fmu/variables.py)


def link_length(fmu: str | Path, mapping: dict[str, Any], parameters: dict[str, Any]) -> float | None:
    """The arm's link length [m], for drawing it: the value the plant will be given for its
    `l`, else its FMU's start value; in an SSP system, the `l` of the component whose output is
    the plant's position. None when the plant has no such parameter (a user's own model)."""
    try:
        if is_system(fmu):
            return _system_link_length(fmu, mapping, parameters)
        if LENGTH in parameters:
            return float(parameters[LENGTH])
        return _start_value(read_description(Path(fmu)).modelVariables, LENGTH)
    except (FMUError, TypeError, ValueError):
        return None


def _system_link_length(fmu: str | Path, mapping: dict[str, Any],
                        parameters: dict[str, Any]) -> float | None:
    plan = plan_system(fmu, mapping, parameters)
    position = plan.outputs.get("position")
    component = plan.components.get(position[0].component) if position and position[0].component else None
    if component is None:
        return None
    for variable, value in component.parameters:  # as bound by the system, SSV or scenario
        if variable.name == LENGTH:
            return float(value)
    return _start_value(component.model_description.modelVariables, LENGTH)


def _start_value(variables: list[Any], name: str) -> float | None:
    for variable in variables:
        if variable.name == name and variable.start is not None:
            return float(variable.start)
    return None
