"""The public entry points: load a spec (with every semantic check) and compile it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .build import (
    build_clf,
    build_constraints,
    build_manifold,
    initial_state,
    initial_state_problems,
    input_bounds,
)
from .controller import Controller
from .reference import make_reference
from .simulate import SimResult, simulate
from .spec import Spec
from .spec import load_spec as _load_spec
from .spec import parse_spec_text as _parse_spec_text

__all__ = ["compile_spec", "load_spec", "loads_spec", "simulate_spec"]


def load_spec(path: str | Path) -> Spec:
    """Load and validate a YAML spec file.

    Every problem (YAML, types, unknown keys, values, CLF positivity, initial state outside the
    safe set) raises one :class:`~geocbf_spec.errors.SpecError` naming the file, key path and line.
    """
    return _load_spec(path, validators=(initial_state_problems,))


def loads_spec(text: str, source: str = "<string>") -> Spec:
    """Like :func:`load_spec` for YAML text."""
    return _parse_spec_text(text, source=source, validators=(initial_state_problems,))


def compile_spec(spec: Spec, *, kind: str | None = None, backend: str | None = None) -> Controller:
    """Build the controller of ``spec`` once (immutable; the per-step path never re-validates).

    Parameters
    ----------
    spec
        A loaded spec.
    kind
        Override ``spec.controller.kind``.
    backend
        Override ``spec.qp.backend`` (``"daqp"`` or ``"cvxpy"``).
    """
    return Controller(
        build_manifold(spec.system),
        build_constraints(spec),
        build_clf(spec),
        make_reference(spec.reference),
        kind=kind or spec.controller.kind,
        kp=spec.controller.kp,
        kd=spec.controller.kd,
        H=np.asarray(spec.qp.H_matrix(), dtype=float),
        lam=spec.qp.lambda_,
        bounds=input_bounds(spec),
        fallback=spec.qp.fallback,
        backend=backend or spec.qp.backend,
        spec=spec,
    )


def simulate_spec(
    spec: Spec,
    *,
    kind: str | None = None,
    t_final: float | None = None,
    dt: float | None = None,
    record_every: int = 1,
    progress: Any = None,
) -> SimResult:
    """Compile ``spec`` and simulate it with its simulation settings (overridable)."""
    ctrl = compile_spec(spec, kind=kind)
    sim = spec.simulation
    q0, v0 = initial_state(spec)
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
    )
