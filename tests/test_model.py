"""The data model refuses malformed steps with one clear message."""

import numpy as np
import pytest

from mts_eval.errors import MtsError
from mts_eval.model import CameraImage, GroundTruth, LoggedValues, Step, Trial


def _img(i=0, shape=(4, 5, 3), dtype=np.uint8):
    return CameraImage(i, np.zeros(shape, dtype), 0)


def test_step_and_trial_roundtrip():
    step = Step(
        0,
        10,
        (_img(0), _img(1)),
        np.eye(4),
        ("j",),
        np.array([0.5]),
        LoggedValues(pixel_sizes=[0.1, 0.2]),
        GroundTruth({0: np.zeros((4, 5), np.uint8)}),
    )
    trial = Trial("t1", "3dmts", (step,), {"theta": 45.0}, "a.bag", "harvey-2019")
    assert len(trial) == 1 and step.image(1).size == (5, 4)
    assert not step.image(0).rgb.flags.writeable
    assert step.position.tolist() == [0, 0, 0]
    with pytest.raises(MtsError, match="no image from camera 7"):
        step.image(7)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: _img(shape=(4, 5)), "RGB uint8"),
        (lambda: _img(dtype=np.uint16), "RGB uint8"),
        (lambda: Step(3, 0, (), np.full((4, 4), np.nan)), "step 3: end-effector pose contains NaN"),
        (lambda: Step(0, 0, (), np.eye(3)), "must be 4x4"),
        (lambda: Step(0, 0, (), np.eye(4), ("a", "b"), np.zeros(1)), "2 joint names"),
        (lambda: Step(0, 0, (_img(1), _img(1)), np.eye(4)), "indices repeat"),
        (lambda: Trial("x", "greedy", ()), "method must be one of"),
        (lambda: CameraImage(0, np.zeros((4, 5, 3), np.uint8), 0, np.zeros((2, 2))), "depth"),
    ],
)
def test_malformed_inputs(make, message):
    with pytest.raises(MtsError, match=message):
        make()
