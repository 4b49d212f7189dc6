"""Quaternions and transforms against SciPy's Rotation (an independent implementation)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from mts_eval.transforms import matrix_to_quat, quat_to_matrix, slerp, to_matrix

quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


@settings(max_examples=200, deadline=None)
@given(quaternions)
def test_quaternion_and_matrix_agree_with_scipy(q):
    q = np.asarray(q) / np.linalg.norm(q)
    rot = quat_to_matrix(*q)
    assert rot == pytest.approx(Rotation.from_quat(q).as_matrix(), abs=1e-12)
    back = np.array(matrix_to_quat(rot))
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9  # q and -q: one rotation


@settings(max_examples=100, deadline=None)
@given(quaternions, quaternions, st.floats(0, 1))
def test_slerp_agrees_with_scipy(a, b, s):
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    # rotations 180 degrees apart (a . b = 0) have two shortest paths, one either way
    # about the axis: each implementation may take either (hypothesis found a = identity,
    # b = 180 degrees about z, s = 0.5: +90 against -90 degrees)
    assume(abs(np.dot(a, b)) > 1e-6)
    ours = quat_to_matrix(*slerp(a, b, s))
    theirs = Slerp([0, 1], Rotation.from_quat([a, b]))([s]).as_matrix()[0]
    # nearly equal quaternions are blended linearly, then normalised: still within 1e-6
    assert ours == pytest.approx(theirs, abs=1e-6)


def test_to_matrix_is_rotation_then_translation():
    T = to_matrix(
        np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    )
    assert T @ np.array([1.0, 0, 0, 1]) == pytest.approx([1, 3, 3, 1], abs=1e-12)
    assert T[3].tolist() == [0.0, 0.0, 0.0, 1.0] and T.shape == (4, 4)


def test_a_zero_quaternion_is_no_rotation_but_nan():
    """Callers refuse it before (tf, the authors' files); asked anyway, NaN, not a raise."""
    assert np.isnan(quat_to_matrix(0.0, 0.0, 0.0, 0.0)).all()
    assert np.isnan(to_matrix(np.zeros(3), np.zeros(4))[:3, :3]).all()
