"""Target and threat estimation: filterpy Kalman filters and the sensing model.

`TargetEKF` / `EkfParams` (ekf.py) filter position observations into position and
velocity (CV or CT model); `observe`, `TargetTracker`, `known_motion_path`
(sensing.py) turn the scenario's detection radius and noise into what the team sees and
predict over the rolling horizon. Pure: no clock, no I/O, randomness injected.
"""

from companion.estimation.ekf import EkfParams, EstimationError, TargetEKF
from companion.estimation.sensing import (
    TargetTracker,
    TrackEstimate,
    known_motion_path,
    observe,
)

__all__ = [
    "EkfParams",
    "EstimationError",
    "TargetEKF",
    "TargetTracker",
    "TrackEstimate",
    "known_motion_path",
    "observe",
]
