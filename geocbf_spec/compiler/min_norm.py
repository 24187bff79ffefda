"""The closed-form hard-CLF law (MATH.md section 4): the H-minimum-norm input of the CLF row."""

from __future__ import annotations

import math

import numpy as np

from geocbf_spec.tolerances import DEFAULT

__all__ = ["clf_min_norm"]


def clf_min_norm(psi0: np.ndarray, c: float, H_inv: np.ndarray) -> tuple[np.ndarray, bool]:
    """Closed-form hard-CLF controller (MATH.md section 4).

    ``v = -max(0, c) H^-1 psi0 / (psi0^T H^-1 psi0)``, the H-minimum-norm v with
    ``psi0.v <= -c``.

    Parameters
    ----------
    psi0
        (n,) u-coefficients of dV/dt.
    c
        ``psi0.u_ff + psi1 + eta V``.
    H_inv
        (n, n) inverse of the (SPD) weight H.

    Returns
    -------
    v, feasible
        Where ``psi0^T H^-1 psi0 <= clf_degenerate`` (on D_CLF) ``v = 0`` and ``feasible`` is
        ``c <= 0``. Non-finite inputs give ``v = 0``, ``feasible = False``.
    """
    psi0 = np.asarray(psi0, dtype=float)
    Hp = np.asarray(H_inv, dtype=float) @ psi0
    q = float(psi0 @ Hp)
    c = float(c)
    if not (math.isfinite(q) and math.isfinite(c) and np.all(np.isfinite(Hp))):
        return np.zeros(Hp.shape), False
    if q <= DEFAULT.clf_degenerate:
        return np.zeros(Hp.shape), c <= 0.0
    if c <= 0.0:
        return np.zeros(Hp.shape), True
    return Hp * (-c / q), True
