"""Scenarios: the schema of a search mission, ground-truth signal fields and built-in cases.

A scenario (a TOML file, or a built-in name) describes the arena, the signal field, the robots,
the mission limits, the policy, optional faults and the seed::

    from scenarios import GaussianMixtureField, load_scenario

    scenario = load_scenario("case4").with_overrides(robots=10, alpha=0.05)
    field = GaussianMixtureField.from_scenario(scenario)
    source, value = field.global_source()

This package is ground truth: ``swarm`` imports it, robots (``agents``) never do. The simulator
service (``scenarios.simulator``) is not re-exported here so that importing the schema does not
pull in the transport.
"""

from scenarios.errors import MISSING, Issue, ScenarioError, ScenarioNotFound
from scenarios.fields import FieldGrid, GaussianMixtureField, LocalMax
from scenarios.loader import (
    builtin_names,
    dumps_scenario,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)
from scenarios.schema import (
    Arena,
    FieldSpec,
    Mission,
    Peak,
    PolicySpec,
    Robots,
    Scenario,
    validate_scenario,
)

__all__ = [
    "MISSING",
    "Arena",
    "FieldGrid",
    "FieldSpec",
    "GaussianMixtureField",
    "Issue",
    "LocalMax",
    "Mission",
    "Peak",
    "PolicySpec",
    "Robots",
    "Scenario",
    "ScenarioError",
    "ScenarioNotFound",
    "builtin_names",
    "dumps_scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_from_dict",
    "validate_scenario",
]
