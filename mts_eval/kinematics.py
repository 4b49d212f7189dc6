"""Robot kinematics with Pinocchio: manipulability m(q) (paper eq. 2) and damped
least-squares IK that places the array's frame at each camera offset (Algorithm 1, line 5).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from mts_eval.errors import MtsError
from mts_eval.method.objective import manipulability_index, manipulability_indices

DEFAULT_FRAME = "camera_link"

# A normal working pose of the default robot: lift 0.40 m, camera_link at about
# (0.55, 0.15, 0.90) m in the base frame looking along base +x (found by IK, rounded).
HOME_Q = np.array([0.3975, 0.0963, -1.3421, 1.8948, -0.5527, 1.6671, 3.1416])


IK_TOL, IK_MAX_ITER, IK_DAMPING = 1e-9, 200, 1e-10  # metres and radians; iterations


@dataclass(frozen=True)
class IkResult:
    """Outcome of one IK solve: joints, whether it met the tolerance, and the final error."""

    q: NDArray[np.float64]
    converged: bool
    iterations: int
    position_error: float
    rotation_error: float


class Robot:
    """A URDF robot and one named frame (the end effector / reference camera)."""

    def __init__(self, urdf: str | Path, frame: str = DEFAULT_FRAME) -> None:
        try:
            self.model = pin.buildModelFromUrdf(str(urdf))
        except (RuntimeError, ValueError) as err:
            raise MtsError(f"URDF {urdf}: cannot be loaded: {err}") from None
        if self.model.nq != self.model.nv:
            raise MtsError(f"URDF {urdf}: continuous or spherical joints are not supported")
        if not self.model.existFrame(frame):
            raise MtsError(f"URDF {urdf}: no frame named {frame!r}")
        self.urdf = str(urdf)
        self.frame = frame
        self.frame_id = self.model.getFrameId(frame)
        self.data = self.model.createData()
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.lower = np.array(self.model.lowerPositionLimit)
        self.upper = np.array(self.model.upperPositionLimit)

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def _check_q(self, q: ArrayLike) -> NDArray[np.float64]:
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape != (self.nq,):
            raise MtsError(f"joint vector must hold {self.nq} values, got {qa.shape}")
        if not np.all(np.isfinite(qa)):
            bad = np.flatnonzero(~np.isfinite(qa)).tolist()
            raise MtsError(f"joint vector must be finite: NaN or inf at index(es) {bad} of q")
        return qa

    def joint_vector(self, names: tuple[str, ...], positions: ArrayLike) -> NDArray[np.float64]:
        """Order recorded joint positions as this model's q; MtsError naming a missing one."""
        by_name = dict(zip(names, np.asarray(positions, dtype=np.float64), strict=True))
        missing = [n for n in self.joint_names if n not in by_name]
        if missing:
            raise MtsError(f"joint state lacks joint(s) {missing} of {Path(self.urdf).name}")
        return np.array([by_name[n] for n in self.joint_names])

    def frame_pose(self, q: ArrayLike) -> NDArray[np.float64]:
        """4x4 pose of the frame in the base frame."""
        qa = self._check_q(q)
        pin.framesForwardKinematics(self.model, self.data, qa)
        return np.array(self.data.oMf[self.frame_id].homogeneous)

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """6 x nq geometric Jacobian of the frame, linear rows first, world-aligned axes."""
        return self._jacobian(self._check_q(q))

    def _jacobian(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )

    def manipulability(self, q: ArrayLike) -> float:
        """Eq. 2: ``m(q) = sqrt(det(J J^T))`` of the frame."""
        return manipulability_index(self.jacobian(q))

    def ik(
        self,
        target: NDArray[np.float64],
        q0: ArrayLike,
        tol: float = IK_TOL,
        max_iter: int = IK_MAX_ITER,
        damping: float = IK_DAMPING,
    ) -> IkResult:
        """Damped least-squares IK for the frame's full 6-D pose, seeded at ``q0``.

        The seed fixes which of the redundant solutions is found; each iterate is clipped
        to the joint limits. ``converged`` is False when the tolerance (metres, radians)
        was not met within ``max_iter``: callers must not use such a q silently.
        """
        return self._ik(
            [pin.SE3(np.asarray(target, dtype=np.float64))], q0, tol, max_iter, damping
        )[0]

    def _ik(
        self, goals: list[pin.SE3], q0: ArrayLike, tol: float, max_iter: int, damping: float
    ) -> list[IkResult]:
        """``ik`` to each of ``goals`` from one seed, the goals' linear algebra stacked
        (one solve a step for all of them; each goal stops on its own)."""
        model, data, fid = self.model, self.data, self.frame_id
        q = np.tile(self._check_q(q0), (len(goals), 1))
        damp = damping * np.eye(6)
        out: dict[int, IkResult] = {}
        active = list(range(len(goals)))
        for it in range(max_iter + 1):
            errs, jacobians, going = [], [], []
            for i in active:
                pin.framesForwardKinematics(model, data, q[i])
                err_se3 = data.oMf[fid].actInv(goals[i])
                err = pin.log6(err_se3).vector
                pos_err = math.hypot(*err_se3.translation.tolist())
                rot_err = math.hypot(*err[3:].tolist())
                done = pos_err < tol and rot_err < tol
                if done or it == max_iter:
                    out[i] = IkResult(q[i].copy(), done, it, pos_err, rot_err)
                    continue
                J = pin.computeFrameJacobian(model, data, q[i], fid, pin.LOCAL)
                jacobians.append(pin.Jlog6(err_se3.inverse()) @ J)
                errs.append(err)
                going.append(i)
            if not going:
                break
            J = np.stack(jacobians)
            Jt = J.transpose(0, 2, 1)
            dq = (Jt @ np.linalg.solve(J @ Jt + damp, np.stack(errs)[..., None]))[..., 0]
            for i, step in zip(going, dq, strict=True):
                q[i] = pin.integrate(model, q[i], step)
            q[going] = np.clip(q[going], self.lower, self.upper)
            active = going
        return [out[i] for i in range(len(goals))]

    def camera_configurations(
        self,
        q: ArrayLike,
        offsets: ArrayLike,
        tol: float = IK_TOL,
        max_iter: int = IK_MAX_ITER,
        damping: float = IK_DAMPING,
    ) -> list[IkResult]:
        """IK of the frame translated by each camera offset (reference-camera frame,
        orientation kept), each seeded at ``q``: the q at which camera i's view is taken."""
        pose = self.frame_pose(q)
        goals = []
        for v in np.asarray(offsets, dtype=np.float64):
            target = pose.copy()
            target[:3, 3] = pose[:3, 3] + pose[:3, :3] @ v
            goals.append(pin.SE3(target))
        return self._ik(goals, q, tol, max_iter, damping)

    def camera_manipulabilities(
        self, q: ArrayLike, offsets: ArrayLike, unreachable: str = "raise"
    ) -> NDArray[np.float64]:
        """m(q_i) for every camera offset (Algorithm 1, lines 5-6). A camera pose the IK
        cannot reach raises MtsError, or with ``unreachable="zero"`` scores m = 0 (the arm
        cannot be there: no manipulability)."""
        results = self.camera_configurations(q, offsets)
        for i, res in enumerate(results):
            if not res.converged and unreachable != "zero":
                raise MtsError(
                    f"IK for camera {i} did not converge (error {res.position_error:.2e} m, "
                    f"{res.rotation_error:.2e} rad)"
                )
        reached = [i for i, res in enumerate(results) if res.converged]
        m = np.zeros(len(results))
        if reached:
            J = np.stack([self._jacobian(results[i].q) for i in reached])
            m[reached] = manipulability_indices(J)
        return m


def default_urdf() -> Path:
    """Path of the shipped UR5-on-lift URDF."""
    return Path(str(resources.files("mts_eval") / "robots" / "ur5_lift.urdf"))


def default_robot() -> Robot:
    """The shipped UR5-on-lift robot with the array at ``camera_link``."""
    return load_robot(str(default_urdf()), DEFAULT_FRAME)


@functools.lru_cache(maxsize=8)
def load_robot(urdf: str, frame: str) -> Robot:
    """A URDF robot with its reference-camera frame, loaded once per process."""
    return Robot(urdf, frame)
