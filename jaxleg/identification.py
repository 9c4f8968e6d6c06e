"""Offline identification and identifiability: least squares over a recorded trajectory, the stacked
regressor, and the directions a reference excites well enough to judge an estimate on."""

from jaxleg._identification import Fit as Fit
from jaxleg._identification import least_squares as least_squares
from jaxleg._identification import stacked_regressor as stacked_regressor
from jaxleg._identification import TrajectoryFit as TrajectoryFit
from jaxleg._identification import trajectory_fit as trajectory_fit
from jaxleg._identifiable import WellDetermined as WellDetermined
from jaxleg._identifiable import well_determined as well_determined
from jaxleg._identifiable import well_determined_error as well_determined_error

__all__ = [
    "Fit",
    "least_squares",
    "stacked_regressor",
    "trajectory_fit",
    "TrajectoryFit",
    "well_determined",
    "well_determined_error",
    "WellDetermined",
]
