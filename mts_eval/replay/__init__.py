"""Replay logged trials offline: recompute p, m, f, the gradient, centring and stopping
under chosen parameters, compare with what the controller logged, and measure the trial.

One trial is read once (streamed); per step, each camera's p is computed for every
threshold of the sweep at once and m for every camera, so any (tau, w1, w2, gradient form,
stopping rule) setting is then pure arithmetic on small arrays (see ``evaluate``).

The package: ``config`` (the setting), ``extract`` (reading and segmenting), ``evaluate``
(pure arithmetic on one trial's arrays) and ``batch`` (many trials).
"""

from mts_eval.replay.batch import BatchResult, failure, located, replay_batch
from mts_eval.replay.config import (
    ARM_STOPS,
    DEFAULTS,
    LOGGED,
    RECORDED_STOP,
    ReplayConfig,
    config_dict,
)
from mts_eval.replay.evaluate import Evaluation, evaluate, manipulability
from mts_eval.replay.extract import TrialData, extract, recorded_params, rig_robot, trial_geometry

__all__ = [
    "ARM_STOPS",
    "DEFAULTS",
    "LOGGED",
    "RECORDED_STOP",
    "BatchResult",
    "Evaluation",
    "ReplayConfig",
    "TrialData",
    "config_dict",
    "evaluate",
    "extract",
    "failure",
    "located",
    "manipulability",
    "recorded_params",
    "replay_batch",
    "rig_robot",
    "trial_geometry",
]
