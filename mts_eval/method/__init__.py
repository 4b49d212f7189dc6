"""The 3DMTS method as pure functions on numpy arrays (paper section III, eqs. 1-9).

No I/O, no ROS types, no CLI: everything here takes and returns arrays and numbers.
"""

from mts_eval.method.accuracy import angle_deg, length_ratio
from mts_eval.method.ascent import ascent_step
from mts_eval.method.filtering import MovingAverage, moving_average
from mts_eval.method.gradient import (
    GradientEstimate,
    directions,
    estimate_gradient,
    forward_differences,
    least_squares_gradient,
    relative_differences,
)
from mts_eval.method.objective import delta_area_pct, manipulability_index, objective
from mts_eval.method.orientation import centring_angles, centring_angles_all
from mts_eval.method.stopping import (
    StopDecision,
    StoppingRule,
    first_stop,
    undecided_step,
    window_means,
)

__all__ = [
    "GradientEstimate",
    "MovingAverage",
    "StopDecision",
    "StoppingRule",
    "angle_deg",
    "ascent_step",
    "centring_angles",
    "centring_angles_all",
    "delta_area_pct",
    "directions",
    "estimate_gradient",
    "first_stop",
    "forward_differences",
    "least_squares_gradient",
    "length_ratio",
    "manipulability_index",
    "moving_average",
    "objective",
    "relative_differences",
    "undecided_step",
    "window_means",
]
