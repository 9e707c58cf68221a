"""Scenarios: the documented keys (`defaults`), loading (`load`: a file found and read by
`document`, its TOML by `toml_text`, its keys and values checked by `checks`), the typed
result every process uses (`model`), and the checks of the FMUs a scenario names (`plants`)."""

from orchestrator.errors import ScenarioError
from orchestrator.scenario.defaults import DEFAULTS, REPO_ROOT, SCENARIO_DIR
from orchestrator.scenario.document import resolve_path
from orchestrator.scenario.load import load
from orchestrator.scenario.model import PlantConfig, Scenario
from orchestrator.scenario.toml_text import parse_override

__all__ = ["DEFAULTS", "REPO_ROOT", "SCENARIO_DIR", "PlantConfig", "Scenario", "ScenarioError", "load",
           "parse_override", "resolve_path"]
