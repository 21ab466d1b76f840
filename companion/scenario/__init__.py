"""Scenario files: the schema as frozen values, safe motion expressions, loading.

Public API (docs/interfaces.md, `companion.scenario`): `load_scenario`,
`scenario_from_dict`, `scenario_to_toml`, `parse_override`, the dataclasses, `Motion`.
Pre-run feasibility checks live in `companion.scenario.checks`.
"""

from companion.scenario.loader import load_scenario, scenario_from_dict
from companion.scenario.model import (
    SHAPES,
    Avoidance,
    Cooperation,
    Estimation,
    Limits,
    ObstacleSpec,
    Origin,
    Rolling,
    Scenario,
    Sensing,
    TargetSpec,
    Tracking,
    UavSpec,
)
from companion.scenario.motion import Motion
from companion.scenario.overrides import parse_override
from companion.scenario.writer import scenario_to_toml

__all__ = [
    "SHAPES", "Avoidance", "Cooperation", "Estimation", "Limits", "Motion", "ObstacleSpec",
    "Origin", "Rolling", "Scenario", "Sensing", "TargetSpec", "Tracking", "UavSpec",
    "load_scenario", "parse_override", "scenario_from_dict", "scenario_to_toml",
]
