"""The public entry points: load a spec (with every semantic check) and compile it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .build import build_spec, initial_state, initial_state_problems, take_built
from .controller import Controller
from .errors import UsageError
from .simulate import SimResult, simulate
from .spec import Spec
from .spec import load_spec as _load_spec
from .spec import parse_spec_text as _parse_spec_text

__all__ = [
    "compile_spec",
    "load_any_spec",
    "load_spec",
    "loads_spec",
    "simulate_product_spec",
    "simulate_spec",
]


def _feasibility_problems(spec: Spec) -> list[tuple[str, str]]:
    """Incompatible constraints: no input satisfies the hard CBF rows at the initial state."""
    from .compiler.feasibility import hard_rows_feasibility

    built = build_spec(spec)
    rows, cs, bounds = built.initial_rows, built.constraints, built.bounds
    ok, detail = hard_rows_feasibility(
        rows.phi0, rows.phi1 + cs.mu * rows.h**3, bounds, input_dim=built.manifold.input_dim
    )
    if ok is not False:
        return []
    within = " within qp.input_bounds" if bounds is not None else ""
    return [
        (
            "constraints",
            f"the constraints are incompatible at the initial state: no input{within} satisfies "
            f"every CBF row phi0_i.u + phi1_i + mu_i h_i^3 >= 0 ({detail}), so the QP is "
            "infeasible at t = 0; widen the input bounds, move initial.q / lower initial.v, or "
            "change gamma / mu",
        )
    ]


def _initial_problems(spec: Spec) -> list[tuple[str, str]]:
    """The load-time semantic checks: the initial state, then (if it is fine) feasibility."""
    problems = initial_state_problems(spec)
    if problems or not spec.constraints:
        return problems
    return _feasibility_problems(spec)


_VALIDATORS = (_initial_problems,)


def load_spec(path: str | Path) -> Spec:
    """Load and validate a YAML spec file.

    Every problem (YAML, types, unknown keys, values, CLF positivity, initial state outside the
    safe set) raises one :class:`~geocbf_spec.errors.SpecError` naming the file, key path and line.
    """
    return _load_spec(path, validators=_VALIDATORS)


def loads_spec(text: str, source: str = "<string>") -> Spec:
    """Like :func:`load_spec` for YAML text."""
    return _parse_spec_text(text, source=source, validators=_VALIDATORS)


def load_any_spec(path: str | Path) -> Any:
    """Load a spec file of either form: a :class:`~geocbf_spec.spec.product.ProductSpec` when
    ``system.manifold`` is a product form (``product``, ``SE3``), else a :class:`Spec` as
    :func:`load_spec` (every check). The spec layer tells the forms apart
    (:func:`geocbf_spec.spec.loader.is_product_data`); the file is read once."""
    from .spec.loader import is_product_data, parse_yaml, path_text, read_spec_bytes
    from .spec.product import loads_product_spec

    raw = read_spec_bytes(path)
    source = path_text(path)
    data, _ = parse_yaml(raw, source=source)
    if is_product_data(data):
        return loads_product_spec(raw, source)
    return _parse_spec_text(raw, source=source, validators=_VALIDATORS)


def compile_spec(spec: Spec, *, kind: str | None = None, backend: str | None = None) -> Controller:
    """Build the controller of ``spec`` once (immutable; the per-step path never re-validates).

    The manifold, constraints, CLF gains and reference are the ones :func:`load_spec` built for
    its checks (:func:`~geocbf_spec.build.take_built`): nothing is built twice.

    Parameters
    ----------
    spec
        A loaded spec.
    kind
        Override ``spec.controller.kind``.
    backend
        Override ``spec.qp.backend`` (``"daqp"`` or ``"cvxpy"``).
    """
    _check_spec(spec, "compile_spec")
    built = take_built(spec)
    return Controller(
        built.manifold,
        built.constraints,
        built.clf,
        built.reference,
        kind=kind or spec.controller.kind,
        kp=spec.controller.kp,
        kd=spec.controller.kd,
        H=np.asarray(spec.qp.H_matrix(), dtype=float),
        lam=spec.qp.lambda_,
        bounds=built.bounds,
        fallback=spec.qp.fallback,
        backend=backend or spec.qp.backend,
        spec=spec,
    )


def simulate_product_spec(
    spec: Any,
    *,
    kind: str | None = None,
    t_final: float | None = None,
    dt: float | None = None,
    record_every: int = 1,
    progress: Any = None,
    max_steps: int | None = None,
) -> SimResult:
    """:func:`simulate_spec` for a :class:`~geocbf_spec.spec.product.ProductSpec`: built by
    :func:`geocbf_spec.products.build_product` (``kind`` overrides ``controller.kind``)."""
    from .products import build_product
    from .spec.product import ProductSpec

    if not isinstance(spec, ProductSpec):
        raise UsageError(
            "simulate_product_spec: spec: expected a ProductSpec (from load_product_spec or "
            f"load_any_spec), got {type(spec).__name__}"
        )
    ctrl, q0, v0 = build_product(spec, kind=kind)
    sim = spec.simulation
    return _simulate_with(ctrl, sim, q0, v0, t_final, dt, record_every, progress, max_steps)


def _simulate_with(
    ctrl: Any,
    sim: Any,
    q0: Any,
    v0: Any,
    t_final: float | None,
    dt: float | None,
    record_every: int,
    progress: Any,
    max_steps: int | None,
) -> SimResult:
    """:func:`simulate` with a spec's ``simulation`` settings, ``t_final`` and ``dt``
    overridable (the one place both spec forms run their closed loop)."""
    return simulate(
        ctrl,
        t_final=t_final if t_final is not None else sim.t_final,
        dt=dt if dt is not None else sim.dt,
        q0=q0,
        v0=v0,
        control_period=sim.control_period,
        project=sim.project,
        record_every=record_every,
        progress=progress,
        max_steps=max_steps,
    )


def _check_spec(spec: Any, who: str) -> None:
    if not isinstance(spec, Spec):
        raise UsageError(
            f"{who}: spec: expected a Spec (from load_spec or loads_spec), got "
            f"{type(spec).__name__}"
        )


def simulate_spec(
    spec: Spec,
    *,
    kind: str | None = None,
    t_final: float | None = None,
    dt: float | None = None,
    record_every: int = 1,
    progress: Any = None,
    max_steps: int | None = None,
) -> SimResult:
    """Compile ``spec`` and simulate it with its simulation settings (overridable).

    The arguments are checked as :func:`geocbf_spec.simulate` checks them (:class:`UsageError`
    naming the argument); a run of more than ``max_steps`` steps ``t_final / dt`` (default
    :data:`geocbf_spec.spec.models.MAX_STEPS`) is refused with the estimate unless
    ``max_steps`` is raised.
    """
    _check_spec(spec, "simulate_spec")
    ctrl = compile_spec(spec, kind=kind)
    sim = spec.simulation
    q0, v0 = initial_state(spec)
    return _simulate_with(ctrl, sim, q0, v0, t_final, dt, record_every, progress, max_steps)
