"""Is the feasible set of the hard CBF rows (and the input box) non-empty at one state?

MATH.md section 6: written in the total input u, the rows ``phi0_i.u + phi1_i + mu_i h_i^3 >= 0``
and a constant box ``u_min <= u <= u_max`` involve neither u_ff nor the reference, so feasibility
is a property of the state alone. The spec loader uses this at the initial state: a spec whose
constraints are incompatible there (the QP infeasible at t = 0) is rejected.
"""

from __future__ import annotations

import numpy as np

from .qp import QPData, QPStructure

__all__ = ["hard_rows_feasibility"]


def hard_rows_feasibility(
    phi0: np.ndarray,
    r: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    backend: str = "daqp",
    input_dim: int | None = None,
) -> tuple[bool | None, str]:
    """Decide whether ``{u : phi0_i.u + r_i >= 0 for all i, lower <= u <= upper}`` is non-empty.

    Parameters
    ----------
    phi0
        (l, n) u-coefficients of the CBF rows (``n`` the input dimension).
    r
        (l,) their u-free parts ``phi1_i + mu_i h_i^3``.
    bounds
        ``(u_min, u_max)`` or None.
    backend
        QP backend name (the verified least-violation LP of the QP layer decides).
    input_dim
        The input dimension ``n`` (the manifold's ``input_dim``); None takes it from ``phi0``'s
        last axis.

    Returns
    -------
    tuple
        ``(True, "")`` if feasible, ``(False, message)`` if certified infeasible, ``(None,
        message)`` if the solvers could not decide (or the data are not finite).
    """
    from . import make_backend  # the package __init__ imports this module's siblings

    phi0 = np.asarray(phi0, dtype=float)
    if phi0.size == 0:
        return True, ""
    n = int(phi0.shape[-1]) if input_dim is None else input_dim
    phi0 = phi0.reshape(-1, n)
    r = np.asarray(r, dtype=float).reshape(-1)
    if not (np.isfinite(phi0).all() and np.isfinite(r).all()):
        return None, "non-finite rows"
    structure = QPStructure(
        kind="clf_cbf_qp",
        H=np.eye(n),
        lam=1.0,
        n_cbf=phi0.shape[0],
        has_bounds=bounds is not None,
        fallback="least_violation",
        input_dim=n,
    )
    lower = upper = None
    if bounds is not None:
        lower, upper = (np.asarray(b, dtype=float) for b in bounds)
    res = make_backend(backend, structure).solve(
        QPData(psi0=np.zeros(n), c=-1.0, phi0=phi0, d=r, lower=lower, upper=upper)
    )
    if res.status == "optimal" or res.feasible:
        return True, ""
    if res.status == "infeasible_fallback":
        t_star = res.least_violation  # the LP's value, passed as a number (not read from text)
        if t_star is None:
            return False, res.message
        return False, f"the least violation of the rows is t* = {t_star:.3g}"
    return None, res.message
