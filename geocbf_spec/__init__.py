"""geocbf: geometric CLF-CBF quadratic-program controllers on R^3, S^2 and SO(3).

>>> import geocbf_spec as gc
>>> spec = gc.load_spec("specs/paper_fig3_spherical_pendulum.yaml")   # doctest: +SKIP
>>> ctrl = gc.compile_spec(spec)                                     # doctest: +SKIP
>>> rows = ctrl.evaluate(0.0, spec.initial.q, spec.initial.v)        # doctest: +SKIP
>>> res = ctrl.step(0.0, spec.initial.q, spec.initial.v)             # doctest: +SKIP
"""

import sys
import types
from typing import TYPE_CHECKING, Any

from .lazy import lazy_exports

if TYPE_CHECKING:
    from .api import compile_spec, load_any_spec, load_spec, loads_spec, simulate_spec
    from .batch import BatchStep, evaluate_batch, simulate_many, step_batch
    from .controller import CONTROLLER_KINDS, Controller, StepResult
    from .errors import GeocbfError, SolverError, SpecError, StateError, UsageError
    from .manifolds import R3, S2, SO3, Manifold
    from .rows import CLFParams, ConstraintSet, Reference, Rows, evaluate_rows
    from .simulate import SimResult, simulate
    from .tolerances import DEFAULT as TOLERANCES
    from .tolerances import Tolerances
    from .verify import VerifyReport, verify_spec

# The public names are imported on first use (PEP 562): ``import geocbf_spec`` -- and so the
# pytest plugin in geocbf_spec.testing, loaded by every pytest session of the environment --
# costs milliseconds, not the seconds of numpy, scipy, pydantic and the kernels.
_EXPORTS = {
    "compile_spec": "api",
    "load_any_spec": "api",
    "load_spec": "api",
    "loads_spec": "api",
    "simulate_spec": "api",
    "BatchStep": "batch",
    "evaluate_batch": "batch",
    "simulate_many": "batch",
    "step_batch": "batch",
    "CONTROLLER_KINDS": "controller",
    "Controller": "controller",
    "StepResult": "controller",
    "GeocbfError": "errors",
    "SolverError": "errors",
    "SpecError": "errors",
    "StateError": "errors",
    "UsageError": "errors",
    "R3": "manifolds",
    "S2": "manifolds",
    "SO3": "manifolds",
    "Manifold": "manifolds",
    "CLFParams": "rows",
    "ConstraintSet": "rows",
    "Reference": "rows",
    "Rows": "rows",
    "evaluate_rows": "rows",
    "SimResult": "simulate",
    "simulate": "simulate",
    "TOLERANCES": "tolerances",
    "Tolerances": "tolerances",
    "VerifyReport": "verify",
    "verify_spec": "verify",
}
_RENAMED = {"TOLERANCES": "DEFAULT"}

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, _RENAMED)


class _Package(types.ModuleType):
    """The package module: ``geocbf_spec.simulate`` stays the function ``simulate`` when the
    submodule of that name is imported (the import system sets the parent's attribute to the
    submodule; an eager ``from .simulate import simulate`` used to set it back)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "simulate" and isinstance(value, types.ModuleType):
            value = value.simulate
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

__version__ = "0.1.0"

__all__ = [
    "CONTROLLER_KINDS",
    "R3",
    "S2",
    "SO3",
    "TOLERANCES",
    "BatchStep",
    "CLFParams",
    "ConstraintSet",
    "Controller",
    "GeocbfError",
    "Manifold",
    "Reference",
    "Rows",
    "SimResult",
    "SolverError",
    "SpecError",
    "StateError",
    "StepResult",
    "Tolerances",
    "UsageError",
    "VerifyReport",
    "compile_spec",
    "evaluate_batch",
    "evaluate_rows",
    "load_any_spec",
    "load_spec",
    "loads_spec",
    "simulate",
    "simulate_many",
    "simulate_spec",
    "step_batch",
    "verify_spec",
]
