"""Small rigid-motion helpers shared by tracking, features and the fusion filter.

Twists are (tx, ty, tz, rx, ry, rz): a translation and a rotation vector, applied as
``make_T(so3_exp(r), t)`` (no SE(3) Jacobian on the translation; right for small steps).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def skew(a: npt.ArrayLike) -> npt.NDArray[np.float64]:
    x, y, z = np.asarray(a, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(phi: npt.ArrayLike) -> npt.NDArray[np.float64]:
    phi = np.asarray(phi, dtype=np.float64)
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * (K @ K)


def so3_log(R: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    c = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * v
    if math.pi - th < 1e-6:
        # near pi: axis from the symmetric part
        A = 0.5 * (R + np.eye(3))
        axis = A[:, int(np.argmax(np.diag(A)))]
        axis = axis / np.linalg.norm(axis)
        return th * axis
    return th / (2.0 * math.sin(th)) * v


def make_T(R: npt.NDArray[np.float64], p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def se3_exp(xi: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """4x4 transform of a twist (tx, ty, tz, rx, ry, rz)."""
    xi = np.asarray(xi, dtype=np.float64)
    return make_T(so3_exp(xi[3:]), xi[:3])


def se3_log(T: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Inverse of :func:`se3_exp`: translation and rotation vector of a transform."""
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


def orthonormalise(R: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The nearest rotation matrix (SVD), removing round-off drift."""
    U, _, Vt = np.linalg.svd(R)
    Rn = U @ Vt
    if np.linalg.det(Rn) < 0:
        U[:, -1] *= -1
        Rn = U @ Vt
    return Rn


def transform_or_identity(T: npt.ArrayLike | None) -> npt.NDArray[np.float64]:
    """A 4x4 float64 copy of ``T``, or the identity for None (optional mounts and start poses)."""
    return np.eye(4) if T is None else np.array(T, dtype=np.float64)
