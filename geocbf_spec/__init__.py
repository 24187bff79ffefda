"""geocbf: geometric CLF-CBF quadratic-program controllers on R^3, S^2 and SO(3).

>>> import geocbf_spec as gc
>>> spec = gc.load_spec("specs/paper_fig3_spherical_pendulum.yaml")   # doctest: +SKIP
>>> ctrl = gc.compile_spec(spec)                                     # doctest: +SKIP
>>> rows = ctrl.evaluate(0.0, spec.initial.q, spec.initial.v)        # doctest: +SKIP
>>> res = ctrl.step(0.0, spec.initial.q, spec.initial.v)             # doctest: +SKIP
"""

from .api import compile_spec, load_spec, loads_spec, simulate_spec
from .batch import BatchStep, simulate_many, step_batch
from .controller import CONTROLLER_KINDS, Controller, StepResult
from .errors import GeocbfError, SolverError, SpecError, StateError, UsageError
from .manifolds import R3, S2, SO3, Manifold
from .rows import CLFParams, ConstraintSet, Reference, Rows, evaluate_rows
from .simulate import SimResult, simulate
from .tolerances import DEFAULT as TOLERANCES
from .tolerances import Tolerances
from .verify import VerifyReport, verify_spec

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
    "evaluate_rows",
    "load_spec",
    "loads_spec",
    "simulate",
    "simulate_many",
    "simulate_spec",
    "step_batch",
    "verify_spec",
]
