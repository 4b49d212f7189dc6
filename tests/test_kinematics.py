"""m(q) against an independent numpy forward kinematics, and IK per camera offset."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mts_eval.errors import MtsError
from mts_eval.geometry import get_geometry
from mts_eval.kinematics import HOME_Q, Robot, default_robot, default_urdf


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _origin(el):
    o = el.find("origin")
    xyz = np.array((o.get("xyz") if o is not None else "0 0 0").split(), float)
    r, p, y = np.array((o.get("rpy", "0 0 0") if o is not None else "0 0 0").split(), float)
    T = np.eye(4)
    T[:3, :3] = _rot([0, 0, 1], y) @ _rot([0, 1, 0], p) @ _rot([1, 0, 0], r)
    T[:3, 3] = xyz
    return T


def numpy_fk(urdf, frame, q):
    """Forward kinematics read straight from the URDF XML, no Pinocchio involved."""
    joints = {j.find("child").get("link"): j for j in ET.parse(urdf).getroot().iter("joint")}
    chain, link = [], frame
    while link in joints:
        chain.append(joints[link])
        link = joints[link].find("parent").get("link")
    T, qi = np.eye(4), iter(q)
    for j in reversed(chain):
        T = T @ _origin(j)
        if j.get("type") in ("revolute", "prismatic"):
            axis = np.array(j.find("axis").get("xyz").split(), float)
            M = np.eye(4)
            if j.get("type") == "revolute":
                M[:3, :3] = _rot(axis, next(qi))
            else:
                M[:3, 3] = axis * next(qi)
            T = T @ M
    return T


def fd_manipulability(urdf, frame, q, h=1e-6):
    J = np.zeros((6, len(q)))
    for k in range(len(q)):
        dq = np.zeros(len(q))
        dq[k] = h
        Tp, Tm = numpy_fk(urdf, frame, q + dq), numpy_fk(urdf, frame, q - dq)
        J[:3, k] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        W = Tp[:3, :3] @ Tm[:3, :3].T
        J[3:, k] = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / (4 * h)
    return np.sqrt(np.linalg.det(J @ J.T))


@pytest.fixture(scope="module")
def robot():
    return default_robot()


def test_default_robot_shape(robot):
    assert robot.nq == 7
    assert robot.joint_names[0] == "lift_joint"
    assert robot.frame == "camera_link"


def test_fk_matches_numpy(robot):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = HOME_Q + rng.uniform(-0.5, 0.5, 7)
        assert np.allclose(
            robot.frame_pose(q), numpy_fk(default_urdf(), "camera_link", q), atol=1e-9
        )


def test_manipulability_matches_finite_differences(robot):
    rng = np.random.default_rng(2)
    for q in [HOME_Q, *(HOME_Q + rng.uniform(-0.8, 0.8, (6, 7)))]:
        q = np.clip(q, robot.lower, robot.upper)
        assert robot.manipulability(q) == pytest.approx(
            fd_manipulability(default_urdf(), "camera_link", q), abs=1e-6
        )


def test_ik_reaches_every_harvey_offset(robot):
    g = get_geometry("harvey-2019")
    pose = robot.frame_pose(HOME_Q)
    for v, res in zip(g.offsets, robot.camera_configurations(HOME_Q, g.offsets), strict=True):
        assert res.converged
        reached = robot.frame_pose(res.q)
        assert np.linalg.norm(reached[:3, 3] - (pose[:3, 3] + pose[:3, :3] @ v)) < 1e-6
        assert np.allclose(reached[:3, :3], pose[:3, :3], atol=1e-6)
        assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
    ms = robot.camera_manipulabilities(HOME_Q, g.offsets)
    assert ms[g.ref_index] == pytest.approx(robot.manipulability(HOME_Q))


def test_ik_of_several_goals_at_once_equals_each_alone(robot):
    """The goals stop at different iterations (one at the seed, one never): each camera's
    result is the one its goal alone gives."""
    offsets = np.array([[0.0, 0, 0], [0.05, 0.02, 0], [3.0, 0, 0], [0.0, -0.12, 0.01]])
    pose = robot.frame_pose(HOME_Q)
    together = robot.camera_configurations(HOME_Q, offsets, max_iter=40)
    assert [r.converged for r in together] == [True, True, False, True]
    assert together[0].iterations == 0 and together[2].iterations == 40
    for v, res in zip(offsets, together, strict=True):
        target = pose.copy()
        target[:3, 3] += pose[:3, :3] @ v
        alone = robot.ik(target, HOME_Q, max_iter=40)
        assert (alone.converged, alone.iterations) == (res.converged, res.iterations)
        assert np.array_equal(alone.q, res.q)
        assert (alone.position_error, alone.rotation_error) == (
            res.position_error,
            res.rotation_error,
        )
    ms = robot.camera_manipulabilities(HOME_Q, offsets, unreachable="zero")
    assert ms[2] == 0.0
    assert ms[1] == robot.manipulability(together[1].q)


def test_ik_reports_unreachable(robot):
    target = robot.frame_pose(HOME_Q)
    target[:3, 3] += [3.0, 0, 0]
    res = robot.ik(target, HOME_Q, max_iter=50)
    assert not res.converged and res.position_error > 1.0
    with pytest.raises(MtsError, match="IK for camera 1 did not converge"):
        robot.camera_manipulabilities(HOME_Q, np.array([[0, 0, 0], [3.0, 0, 0]]))


def test_bad_urdf_and_frame(tmp_path, robot):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot")
    with pytest.raises(MtsError, match=r"bad\.urdf"):
        Robot(bad)
    with pytest.raises(MtsError, match="no frame named 'nope'"):
        Robot(default_urdf(), "nope")
    with pytest.raises(MtsError, match="lacks joint"):
        robot.joint_vector(("lift_joint",), [0.1])


def test_ik_meets_the_whole_pose_within_the_joint_limits():
    """A converged IK meets the orientation as well as the position (a goal turned 0.3
    rad in place was 'converged' at once by position alone in a mutant), and never leaves
    the joint limits: a goal 0.45 m down or 0.7 m up takes the lift to its end stop, where
    an unclipped solve had it at -0.013 or 1.036 m and called that converged."""
    robot = default_robot()
    home = robot.frame_pose(HOME_Q)
    turned = home.copy()
    c, s = np.cos(0.3), np.sin(0.3)
    turned[:3, :3] = home[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    res = robot.ik(turned, HOME_Q)
    assert res.converged and res.rotation_error < 1e-6
    np.testing.assert_allclose(robot.frame_pose(res.q), turned, atol=1e-6)
    for dz in (-0.45, -0.5, 0.7):
        goal = home.copy()
        goal[2, 3] += dz
        res = robot.ik(goal, HOME_Q)
        assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper), dz
        if res.converged:
            np.testing.assert_allclose(robot.frame_pose(res.q), goal, atol=1e-6)


def test_fk_error_is_the_move_each_gives_in_its_first_frame():
    """fk_error_mm compares moves from the first step, each in its own first frame: FK in
    another base frame (turned and shifted) agrees exactly; an FK that moves the camera
    5 mm further along its own x at one step is 5 mm off."""
    from scipy.spatial.transform import Rotation

    from mts_eval.replay.extract import fk_error_mm

    rng = np.random.default_rng(3)
    poses = []
    for _ in range(4):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
        T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        poses.append(T)
    base = np.eye(4)
    base[:3, :3] = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    base[:3, 3] = [2.0, -1.0, 0.5]
    shift = np.eye(4)
    shift[0, 3] = 0.005  # 5 mm along the camera's own x

    class Fake:
        def __init__(self, shift_at: int) -> None:
            self.shift_at = shift_at

        def frame_pose(self, q):
            k = int(q[0])
            return base @ poses[k] @ (shift if k == self.shift_at else np.eye(4))

    qs = np.arange(4.0)[:, None]
    assert fk_error_mm(Fake(-1), qs, poses) == pytest.approx(0.0, abs=1e-9)
    assert fk_error_mm(Fake(2), qs, poses) == pytest.approx(5.0, abs=1e-9)
