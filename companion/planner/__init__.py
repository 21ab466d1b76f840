"""The paper's method as pure numpy: LGVF tracking, phase coordination, cooperation,
IIFDS obstacle avoidance and the eq. (3) limits, behind one `Planner` object.

No I/O, no clock, no globals: time and randomness are arguments. See docs/planner.md.
"""

from companion.planner.limits import FlightLimits, SampleCheck, check_sample, limit_velocity
from companion.planner.obstacles import ObstacleField, ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, PlanStep, TeamSnapshot

__all__ = [
    "AvoidanceSettings",
    "FlightLimits",
    "ObstacleField",
    "ObstacleState",
    "PlanStep",
    "Planner",
    "PlannerParams",
    "SampleCheck",
    "TeamSnapshot",
    "check_sample",
    "limit_velocity",
]
