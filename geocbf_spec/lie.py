"""Small numerically safe kernels on so(3)/SO(3), batched over leading axes.

Every function accepts arrays with arbitrary leading batch dimensions: vectors are ``(..., 3)``,
matrices ``(..., 3, 3)``. This module depends on numpy only, so both the spec layer (rotation
inputs) and the manifolds can use it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .tolerances import DEFAULT

_I3 = np.eye(3)
_I3.setflags(write=False)

Array = NDArray[np.float64]

__all__ = [
    "exp_so3",
    "hat",
    "log_so3",
    "matrix_to_quaternion",
    "project_so3",
    "quaternion_to_matrix",
    "rotation_angle",
    "rotation_residual",
    "vee",
]


def hat(w: ArrayLike) -> Array:
    """Skew matrix of ``w``: ``hat(w) @ x == cross(w, x)``; shape ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    if w.shape == (3,):  # one vector (the simulator's SO3 flow): ~10x cheaper than the stacks
        a, b, c = w.tolist()
        return np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])
    z = np.zeros(w.shape[:-1])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return np.stack(
        [
            np.stack([z, -zz, y], axis=-1),
            np.stack([zz, z, -x], axis=-1),
            np.stack([-y, x, z], axis=-1),
        ],
        axis=-2,
    )


def vee(S: ArrayLike) -> Array:
    """Inverse of :func:`hat` applied to the skew part of ``S``: ``(..., 3, 3) -> (..., 3)``."""
    S = np.asarray(S, dtype=float)
    # np.array + moveaxis: the same values as np.stack(axis=-1), ~5x cheaper for one matrix
    out = 0.5 * np.array(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]]
    )
    return out if out.ndim == 1 else np.moveaxis(out, 0, -1)


def exp_so3(w: ArrayLike) -> Array:
    """Rodrigues' formula ``exp(hat(w))`` with Taylor series below ``DEFAULT.small_angle``."""
    w = np.asarray(w, dtype=float)
    th2 = np.sum(w * w, axis=-1)
    th = np.sqrt(th2)
    small = th < DEFAULT.small_angle
    ths = np.where(small, 1.0, th)
    # A = sin(t)/t, Bc = (1 - cos t)/t^2, with series where t is small.
    A = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    Bc = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    K = hat(w)
    I = np.broadcast_to(np.eye(3), K.shape)
    return I + A[..., None, None] * K + Bc[..., None, None] * (K @ K)


def rotation_angle(R: ArrayLike) -> Array:
    """Angle in ``[0, pi]`` of the rotation ``R`` (robust near 0 and pi via atan2)."""
    R = np.asarray(R, dtype=float)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    s = np.linalg.norm(vee(R), axis=-1)
    return np.arctan2(s, c)


def log_so3(R: ArrayLike) -> Array:
    """``vee(log R)`` in the ball of radius pi; safe small-angle and near-pi branches."""
    R = np.asarray(R, dtype=float)
    th = rotation_angle(R)
    v = vee(R)  # = sin(th) * axis
    small = th < DEFAULT.small_angle
    near_pi = th > np.pi - DEFAULT.near_pi
    regular = ~(small | near_pi)
    ths = np.where(regular, th, 1.0)
    scale = np.where(small, 1.0 + th * th / 6.0, np.where(regular, th / np.sin(ths), 0.0))
    out = scale[..., None] * v
    if np.any(near_pi):
        # Near pi, sin(th) ~ 0: recover the axis from the symmetric part
        # R + R^T = 2 a a^T (1-c) + 2c I.
        Rn = R[near_pi]
        thn = th[near_pi]
        c = np.cos(thn)
        Bm = (Rn + np.swapaxes(Rn, -1, -2)) / 2.0 - c[..., None, None] * np.eye(3)
        Bm = Bm / (1.0 - c)[..., None, None]
        diag = np.diagonal(Bm, axis1=-2, axis2=-1)
        k = np.argmax(diag, axis=-1)
        idx = np.arange(len(k))
        a = Bm[idx, :, k] / np.sqrt(np.maximum(diag[idx, k], 1e-300))[..., None]
        # Fix the sign with the (small) antisymmetric part when it is informative.
        sgn = np.sign(np.sum(a * v[near_pi], axis=-1))
        sgn = np.where(sgn == 0, 1.0, sgn)
        out[near_pi] = (sgn * thn)[..., None] * a
    return out


def quaternion_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix of the unit quaternion ``[w, x, y, z]`` (normalised here)."""
    # A fresh local keeps the ndarray type: re-binding the ArrayLike parameter to the
    # (Any-typed) quotient would widen it back to ArrayLike for mypy.
    qa = np.asarray(q, dtype=float)
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    w, x, y, z = qa[..., 0], qa[..., 1], qa[..., 2], qa[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quaternion(R: ArrayLike) -> Array:
    """Unit quaternion ``[w, x, y, z]`` (w >= 0) of the rotation ``R``."""
    w = log_so3(R)
    th = np.linalg.norm(w, axis=-1)
    ths = np.where(th < 1e-300, 1.0, th)
    axis = w / ths[..., None]
    q = np.concatenate([np.cos(th / 2)[..., None], np.sin(th / 2)[..., None] * axis], axis=-1)
    return q


def project_so3(M: ArrayLike) -> Array:
    """Closest rotation (Frobenius) to ``M`` via SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    return (U * D[..., None, :]) @ Vt


def rotation_residual(R: ArrayLike) -> Array:
    """``max(||R^T R - I||_F, |det R - 1|)``: 0 on SO(3)."""
    R = np.asarray(R, dtype=float)
    orth = np.linalg.norm(R.swapaxes(-1, -2) @ R - _I3, axis=(-2, -1))
    return np.maximum(orth, np.abs(np.linalg.det(R) - 1.0))
