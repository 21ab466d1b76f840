"""The paper's method as pure numpy: LGVF tracking, phase coordination, cooperation,
IIFDS obstacle avoidance and the eq. (3) limits, behind one `Planner` object.

No I/O, no clock, no globals: time and randomness are arguments. See docs/planner.md.
"""

from companion.planner.limits import FlightLimits, check_sample, limit_velocity
from companion.planner.params import PlannerParams

__all__ = ["FlightLimits", "PlannerParams", "check_sample", "limit_velocity"]
