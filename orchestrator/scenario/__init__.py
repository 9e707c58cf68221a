"""Scenarios: the documented keys (`defaults`), loading and checking (`load`), the typed
result every process uses (`model`), and the checks of the FMUs a scenario names (`plants`)."""

from orchestrator.errors import ScenarioError
from orchestrator.scenario.defaults import DEFAULTS, REPO_ROOT, SCENARIO_DIR
from orchestrator.scenario.load import load, parse_override, resolve_path
from orchestrator.scenario.model import PlantConfig, Scenario

__all__ = ["DEFAULTS", "REPO_ROOT", "SCENARIO_DIR", "PlantConfig", "Scenario", "ScenarioError", "load",
           "parse_override", "resolve_path"]
