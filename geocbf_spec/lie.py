"""Small numerically safe kernels on so(3)/SO(3), batched over leading axes.

Every function accepts arrays with arbitrary leading batch dimensions: vectors are ``(..., 3)``,
matrices ``(..., 3, 3)``. This module depends on numpy only, so both the spec layer (rotation
inputs) and the manifolds can use it.
"""

from __future__ import annotations

import math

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


def _quaternion(R: Array) -> Array:
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` of ``R`` (Markley's method).

    For a rotation, ``K = 4 q q^T`` has entries that are sums (symmetric part) and differences
    (skew part) of entries of ``R``; its row ``k`` with the largest diagonal entry
    (``4 q_k^2 >= 1``), divided by its norm, is ``q`` to a few ulp at every angle. Near pi the
    axis comes from the symmetric part and ``w`` (the sign) from the skew part, with no division
    by sin(theta). At ``w = 0`` (angle pi) the axis component of largest magnitude is positive.
    """
    if R.shape == (3, 3):  # one matrix: plain floats, ~5x cheaper than the stacks
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
        tr = r00 + r11 + r22
        sx, sy, sz = r21 - r12, r02 - r20, r10 - r01
        pxy, pxz, pyz = r01 + r10, r02 + r20, r12 + r21
        d = max(tr, r00, r11, r22)
        if d == tr:
            row = [1.0 + tr, sx, sy, sz]
        elif d == r00:
            row = [sx, 1.0 + r00 - r11 - r22, pxy, pxz]
        elif d == r11:
            row = [sy, pxy, 1.0 - r00 + r11 - r22, pyz]
        else:  # r22 (or NaN: every row holds all nine entries, so NaN propagates)
            row = [sz, pxz, pyz, 1.0 - r00 - r11 + r22]
        q1 = np.array(row)
        n1 = float(np.sqrt(q1 @ q1))
        if not math.isfinite(n1):  # inf or NaN anywhere in R: all NaN, never a partial answer
            return np.full(4, math.nan)
        q1 /= n1
        return -q1 if q1[0] < 0.0 else q1
    shape = R.shape[:-2]
    # one contiguous row per entry: ~2x cheaper than strided R[..., i, j] views
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.reshape(-1, 9).T.copy()
    tr = r00 + r11 + r22
    K = np.empty((4, 4, tr.size))
    K[0, 0] = 1.0 + tr
    K[1, 1] = 1.0 + r00 - r11 - r22
    K[2, 2] = 1.0 - r00 + r11 - r22
    K[3, 3] = 1.0 - r00 - r11 + r22
    K[0, 1] = K[1, 0] = r21 - r12  # skew part: 4 w (x, y, z)
    K[0, 2] = K[2, 0] = r02 - r20
    K[0, 3] = K[3, 0] = r10 - r01
    K[1, 2] = K[2, 1] = r01 + r10  # symmetric part: 4 (xy, xz, yz)
    K[1, 3] = K[3, 1] = r02 + r20
    K[2, 3] = K[3, 2] = r12 + r21
    k = np.argmax(np.stack([tr, r00, r11, r22]), axis=0)  # as the one-matrix path
    q = K[k, :, np.arange(tr.size)]  # (N, 4): row k of each K
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    n[~np.isfinite(n)] = np.nan  # inf or NaN anywhere in R: all NaN, never a partial answer
    q /= n[:, None]
    np.negative(q, out=q, where=q[:, :1] < 0.0)
    return q.reshape(*shape, 4)


def log_so3(R: ArrayLike) -> Array:
    """``vee(log R)`` in the ball of radius pi, accurate to a few ulp at every angle.

    From the quaternion of :func:`_quaternion`: ``theta = 2 atan2(|(x, y, z)|, w)`` with
    ``w >= 0``, so ``theta`` is in ``[0, pi]``; at ``theta = pi`` (``w = 0``) the sign is the
    one that makes the largest component of the axis positive.
    """
    q = _quaternion(np.asarray(R, dtype=float))
    v = q[..., 1:]
    n = np.sqrt(np.sum(v * v, axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        # 2 atan2(n, w) / n -> 2 / w = 2 as n -> 0: no 0/0 at the identity
        scale = np.where(n > 0.0, 2.0 * np.arctan2(n, q[..., 0]) / n, 2.0)
    return scale[..., None] * v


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
    """Unit quaternion ``[w, x, y, z]`` (w >= 0) of the rotation ``R``, to a few ulp.

    At ``w = 0`` (angle pi) the sign is the one :func:`log_so3` uses.
    """
    return _quaternion(np.asarray(R, dtype=float))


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
