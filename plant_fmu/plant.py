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
from plant_fmu.validate import check_fmu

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
