"""The QP layer, backend independent: structure, data, result, row scaling, checks, fallbacks.

MATH.md section 4 is the contract. Every backend solves the same *canonical scaled problem*
(see :class:`QPWorkspace`)::

    minimise   1/2 z^T P z + f^T z      subject to   A z <= b        (multipliers mu >= 0)

with ``z = [v, delta]`` (``z = v`` for the safety filter), ``v`` in R^n (``n`` the input
dimension, :attr:`QPStructure.input_dim`: the manifold's ``input_dim``). Every row is one-sided
-- the box ``lower <= v <= upper`` is written as 2n rows -- so a multiplier's sign is known a
priori and the KKT test is three dot products (``P z + f + A^T mu = 0``, ``mu >= 0``,
``mu . (b - A z) = 0``).

Scaling (why): the cubic term ``mu h^3`` makes right-hand sides of inactive rows ~1e4, and rows
whose coefficients are tiny are close to the singular set D. Dividing each CBF row by the norm of
its v-coefficients makes every row's slack a distance in v-space, so one absolute tolerance means
the same thing for every row and every state. The CLF row is divided by the norm of its *whole*
coefficient vector ``sqrt(|psi0|^2 + 1)``: it is >= 1, so the row never degenerates, even on
D_CLF where ``psi0 = 0`` (the delta coefficient keeps it well defined), and it is an equivalent
problem (dividing only the v-part would change it).

The backends only provide ``_solve_qp`` / ``_solve_lp`` on the canonical arrays; everything that
decides what the caller sees -- acceptance checks, statuses, the least-violation LP and the
relaxed second stage, the zero fallback -- lives in one place (:mod:`.qp_backend_base`), so the
two backends cannot drift.

The layer is split by responsibility (this module re-exports every public name, so imports
from ``geocbf_spec.compiler.qp`` keep working):

* :mod:`.qp_problem` -- statuses, tolerances, :class:`QPStructure`, :class:`QPData`,
  :class:`QPResult`, the :class:`Backend` protocol;
* :mod:`.qp_workspace` -- :class:`QPWorkspace`, the canonical scaled arrays and their checks;
* :mod:`.qp_backend_base` -- :class:`QPBackendBase`, acceptance, recovery and fallbacks;
* :mod:`.min_norm` -- :func:`clf_min_norm`, the closed-form hard-CLF law.
"""

from __future__ import annotations

from .min_norm import clf_min_norm
from .qp_backend_base import QPBackendBase
from .qp_problem import (
    BIG,
    ERROR,
    FALLBACKS,
    INACCURATE,
    INFEASIBLE,
    KINDS,
    OPTIMAL,
    QP_DEFAULT,
    STATUSES,
    Backend,
    Fallback,
    Kind,
    QPData,
    QPResult,
    QPStructure,
    QPTolerances,
    Status,
)
from .qp_workspace import QPWorkspace

__all__ = [
    # re-exported from the modules the layer was split into (importable here as before)
    "BIG",
    "ERROR",
    "FALLBACKS",
    "INACCURATE",
    "INFEASIBLE",
    "KINDS",
    "OPTIMAL",
    "QP_DEFAULT",
    "STATUSES",
    "Backend",
    "Fallback",
    "Kind",
    "QPBackendBase",
    "QPData",
    "QPResult",
    "QPStructure",
    "QPTolerances",
    "QPWorkspace",
    "Status",
    "clf_min_norm",
]
