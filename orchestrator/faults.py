"""Faults that end a run, worded for the one line a user reads."""

from __future__ import annotations

from plant_fmu.adapter import FMUError


class PlantFault(Exception):
    """Follower i's FMU failed (NaN output, doStep error) under torque u."""

    def __init__(self, node: int, torque: float, cause: FMUError) -> None:
        likely = ("likely cause: the sampled loop is unstable (gains too high for the control period)"
                  if abs(torque) > 1e6 or "finite" in str(cause) or "nan" in str(cause).lower()
                  else "likely cause: the plant model")
        super().__init__(f"plant of agent {node} failed under u = {torque:g}: {cause}; {likely}")
        self.node = node
