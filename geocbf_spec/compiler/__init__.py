"""The QP layer of geocbf: one problem (MATH.md section 4), two backends of identical semantics.

``DaqpBackend`` (default; exact active set, a few microseconds) and ``CvxpyBackend`` (the
reference: a DPP problem built once, solved by Clarabel). Both share the row scaling, the
acceptance checks and the fallbacks in :mod:`geocbf_spec.compiler.qp`. This package works on plain
arrays and imports nothing from ``spec``, ``manifolds`` or ``rows``.

cvxpy is imported lazily (only when the cvxpy backend is used): it costs ~1 s at import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .daqp_backend import DaqpBackend
from .qp import (
    FALLBACKS,
    KINDS,
    QP_DEFAULT,
    STATUSES,
    Backend,
    QPData,
    QPResult,
    QPStructure,
    QPTolerances,
    clf_min_norm,
)

if TYPE_CHECKING:
    from .cvxpy_backend import CvxpyBackend

__all__ = [
    "BACKENDS",
    "FALLBACKS",
    "KINDS",
    "QP_DEFAULT",
    "STATUSES",
    "Backend",
    "CvxpyBackend",
    "DaqpBackend",
    "QPData",
    "QPResult",
    "QPStructure",
    "QPTolerances",
    "clf_min_norm",
    "make_backend",
]

BACKENDS: tuple[str, ...] = ("daqp", "cvxpy")
"""Names accepted by :func:`make_backend`; the first is the default."""


def make_backend(name: str, structure: QPStructure, **kwargs: Any) -> Backend:
    """Build a backend by name.

    Parameters
    ----------
    name
        ``"daqp"`` (default, fast) or ``"cvxpy"`` (reference).
    structure
        The compiled problem structure.
    **kwargs
        Passed to the backend (``tol=``, ``qp_tol=``).

    Returns
    -------
    Backend
        A compiled backend; call ``.solve(data)`` every step.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`BACKENDS`.
    """
    if name == "daqp":
        return DaqpBackend(structure, **kwargs)
    if name == "cvxpy":
        from .cvxpy_backend import CvxpyBackend

        return CvxpyBackend(structure, **kwargs)
    raise ValueError(f"unknown QP backend {name!r}: expected one of {', '.join(BACKENDS)}")


def __getattr__(attr: str) -> Any:
    if attr == "CvxpyBackend":
        from .cvxpy_backend import CvxpyBackend

        return CvxpyBackend
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")
