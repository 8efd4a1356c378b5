"""The 7-DoF grasp of L2G: two contacts and the angle of the gripper plane.

A grasp is ``(c1, c2, theta)``. Its centre is the midpoint of the contacts and its width their
distance. The grasp axis X points from the centre to c1, flipped so that X_z >= 0;
``tY = normalise(z x X)`` and ``tZ = X x tY``; the approach ``Z = cos(theta) tY + sin(theta) tZ``
points from the grasp centre towards the palm, and ``Y = Z x X``. So theta = pi/2 is a grasp from
straight above and theta in [0, pi] keeps the hand off the floor. The hand frame's columns are
(X, Y, Z): the fingers close along X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

_Z = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])
#: Below this norm a cross product is treated as zero (a vertical grasp axis).
DEGENERATE = 1e-9


def grasp_axis(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Unit grasp axis X, ``(3,)``, from the centre towards c1, flipped so that X_z >= 0."""
    d = np.asarray(c1, dtype=np.float64) - np.asarray(c2, dtype=np.float64)
    norm = np.linalg.norm(d)
    if norm < DEGENERATE:
        raise ValueError("the two contacts coincide")
    x = d / norm
    return -x if x[2] < 0 else x


def approach_basis(x_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(tY, tZ)``, both ``(3,)``: the unit vectors spanning the approaches of grasp axis X."""
    ty = np.cross(_Z, x_axis)
    if np.linalg.norm(ty) < DEGENERATE:
        ty = np.cross(_X, x_axis)
    ty /= np.linalg.norm(ty)
    return ty, np.cross(x_axis, ty)


def grasp_rotation(c1: np.ndarray, c2: np.ndarray, theta: float) -> np.ndarray:
    """The hand frame, ``(3, 3)``, columns X (closing), Y, Z (approach: centre towards palm)."""
    x = grasp_axis(c1, c2)
    ty, tz = approach_basis(x)
    z = np.cos(theta) * ty + np.sin(theta) * tz
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def approach_angles(count: int) -> np.ndarray:
    """``(count,)`` angles in [0, pi], ordered from straight above (pi/2) outwards."""
    fan = np.linspace(0.0, np.pi, count)
    return fan[np.argsort(np.abs(fan - np.pi / 2), kind="stable")]


@dataclass(frozen=True)
class Grasp:
    """One grasp: contacts ``c1``, ``c2`` ``(3,)`` in metres, angle ``theta``, the network's
    score, and its analytic stability S where it was checked (NaN where not)."""

    c1: np.ndarray
    c2: np.ndarray
    theta: float
    score: float = float("nan")
    stability: float = float("nan")

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.c1) + np.asarray(self.c2)) / 2.0

    @property
    def width(self) -> float:
        return float(np.linalg.norm(np.asarray(self.c1) - np.asarray(self.c2)))

    @property
    def rotation(self) -> np.ndarray:
        return grasp_rotation(self.c1, self.c2, self.theta)

    @property
    def quaternion(self) -> np.ndarray:
        """``(4,)`` as x, y, z, w (pybullet's and scipy's order)."""
        return Rotation.from_matrix(self.rotation).as_quat()

    def to_json(self) -> dict:
        """The predictor's JSON form (``docs/data.md``)."""
        return {
            "c1": [float(v) for v in self.c1],
            "c2": [float(v) for v in self.c2],
            "angle": float(self.theta),
            "width": self.width,
            "score": float(self.score),
            "stability": float(self.stability) if np.isfinite(self.stability) else None,
            "position": [float(v) for v in self.center],
            "quaternion": [float(v) for v in self.quaternion],
        }
