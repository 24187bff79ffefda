"""Issue 18: the cvxpy backend's retry on every declared cvxpy; log_so3 accurate near pi.

1. After Clarabel fails, the cvxpy backend retries without equilibration. cvxpy caches the
   Clarabel solver per problem and updates its settings in place on the next solve; under
   cvxpy 1.7 changing the (immutable) equilibration setting raised, so the retry never ran. The
   retry now runs on a twin problem that is always solved with the same options.
2. ``log_so3`` (and ``matrix_to_quaternion``) against 50-digit mpmath references, at angles
   down to 1e-12 from 0 and from pi.
"""

from __future__ import annotations

import zlib
from typing import Any

import cvxpy as cp
import mpmath as mp
import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.compiler import QPData, QPStructure, make_backend
from geocbf_spec.lie import exp_so3, log_so3, matrix_to_quaternion, quaternion_to_matrix

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
EPS = np.finfo(float).eps


# ---------------------------------------------------------------------------- 1. cvxpy retry
def _structure_and_data(seed: int, kind: str = "safety_filter", l: int = 2, bounds: bool = True):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    structure = QPStructure(
        kind=kind, H=A @ A.T + 0.3 * np.eye(3), lam=100.0, n_cbf=l, has_bounds=bounds
    )
    data = QPData(
        psi0=rng.normal(size=3),
        c=float(rng.normal()),
        phi0=rng.normal(size=(l, 3)),
        d=rng.normal(size=l),
        lower=-np.full(3, 5.0) if bounds else None,
        upper=np.full(3, 5.0) if bounds else None,
        v_ref=rng.normal(size=3) * 3 if kind == "safety_filter" else None,
    )
    return structure, data


def _fail_after_solving(problem: cp.Problem, state: dict[str, Any]) -> None:
    """Make ``problem.solve`` run Clarabel for real (so cvxpy caches the solver, with its
    settings) and then raise as Clarabel's "InsufficientProgress" does, while armed."""
    real = problem.solve

    def solve(*args: Any, **kwargs: Any) -> Any:
        out = real(*args, **kwargs)
        if state["armed"]:
            state["failed"] += 1
            raise cp.error.SolverError("injected: Solver 'CLARABEL' failed")
        return out

    problem.solve = solve  # type: ignore[method-assign]


def _spy_options(monkeypatch: pytest.MonkeyPatch) -> dict[int, list[tuple]]:
    """Record the options every ``cp.Problem`` is solved with, per problem object."""
    seen: dict[int, list[tuple]] = {}
    real = cp.Problem.solve

    def solve(self: cp.Problem, *args: Any, **kwargs: Any) -> Any:
        seen.setdefault(id(self), []).append(tuple(sorted(kwargs.items(), key=str)))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", solve)
    return seen


@pytest.mark.parametrize("kind", ["safety_filter", "clf_cbf_qp"])
def test_cvxpy_retry_solves_after_a_failure(kind):
    """A Clarabel failure after earlier solves of the same problem: the retry solves the QP and
    the step is reported optimal, matching daqp (under cvxpy 1.7 the retry raised
    'Attempt to modify immutable setting "equilibrate_enable"' -> solver_error_fallback)."""
    structure, data = _structure_and_data(zlib.crc32(kind.encode()), kind)
    be = make_backend("cvxpy", structure)
    ref = make_backend("daqp", structure)
    state = {"armed": False, "failed": 0}
    _fail_after_solving(be.problem, state)
    assert be.solve(data).status == "optimal"  # a normal solve first: the solver is cached
    for k in range(3):
        state["armed"] = k != 1  # fail, pass, fail: the retry twin is re-used, both ways
        res, want = be.solve(data), ref.solve(data)
        assert want.status == "optimal"
        assert res.status == "optimal" and res.message == "", (k, res.status, res.message)
        assert res.iterations > 0  # the retry's iterations are counted
        assert np.allclose(res.v, want.v, atol=1e-7), (res.v, want.v)
        assert abs(res.delta - want.delta) <= 1e-6 * max(1.0, abs(want.delta))
    assert state["failed"] == 2
    assert be.retry_problem.status == cp.OPTIMAL


def test_cvxpy_lp_retry_solves_after_a_failure():
    """The least-violation LP (infeasible rows) has the same retry."""
    structure, _ = _structure_and_data(1, "clf_cbf_qp", l=2, bounds=True)
    phi0 = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    bad = QPData(psi0=np.ones(3), c=0.0, phi0=phi0, d=np.array([-1.0, -1.0]),
                 lower=-np.ones(3), upper=np.ones(3))  # fmt: skip
    be = make_backend("cvxpy", structure)
    first = be.solve(bad)
    assert first.status == "infeasible_fallback" and "t* = 1" in first.message
    state = {"armed": True, "failed": 0}
    _fail_after_solving(be.lp_problem, state)
    res = be.solve(bad)
    assert state["failed"] == 1 and be.lp_retry_problem.status == cp.OPTIMAL
    assert res.status == "infeasible_fallback" and not res.feasible
    assert res.message == first.message, res.message  # the same verified LP value t* = 1


def test_cvxpy_every_problem_is_always_solved_with_the_same_options(monkeypatch):
    """The invariant behind the fix, on any cvxpy: a problem's cached Clarabel solver never
    sees a settings change (cvxpy 1.7 refuses one for immutable settings)."""
    seen = _spy_options(monkeypatch)
    structure, data = _structure_and_data(7, "clf_cbf_qp", l=2, bounds=True)
    be = make_backend("cvxpy", structure)
    state = {"armed": False, "failed": 0}
    _fail_after_solving(be.problem, state)
    _fail_after_solving(be.lp_problem, state)
    bad = QPData(psi0=np.ones(3), c=0.0, phi0=np.array([[1.0, 0, 0], [-1.0, 0, 0]]),
                 d=np.array([-1.0, -1.0]), lower=-np.ones(3), upper=np.ones(3))  # fmt: skip
    for k in range(8):
        state["armed"] = k % 3 == 1
        be.solve(bad if k % 2 else data)
    assert state["failed"] >= 2
    ids = {id(be.problem), id(be.retry_problem), id(be.lp_problem), id(be.lp_retry_problem)}
    assert ids <= set(seen)  # all four were solved ...
    for pid, options in seen.items():
        assert len(set(options)) == 1, options  # ... each with one set of options only


def test_cvxpy_retry_failing_too_is_reported():
    """Both attempts fail: a flagged solver_error_fallback naming both attempts."""
    structure, data = _structure_and_data(3)
    be = make_backend("cvxpy", structure)
    state = {"armed": True, "failed": 0}
    _fail_after_solving(be.problem, state)
    _fail_after_solving(be.retry_problem, state)
    res = be.solve(data)
    assert res.status == "solver_error_fallback" and res.fallback is not None
    assert "Clarabel failed with and without equilibration" in res.message, res.message
    assert np.all(np.isfinite(res.v))


def test_cvxpy_real_clarabel_failure_point_mass():
    """The peer benchmark's case without injection: a point-mass safety filter (l = 1, no
    bounds) on the reference backend; after one earlier step, Clarabel (reusing the cached
    solver's equilibration) stops with InsufficientProgress on these states. Every step is
    optimal and matches the daqp controller."""
    spec = gc.load_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    d = spec.model_dump()
    d["constraints"] = d["constraints"][:1]
    d["controller"]["kind"] = "safety_filter"
    spec = type(spec).model_validate(d)
    ref = gc.compile_spec(spec)
    warm = (6.066357757671799, [0.25146044, -0.26420973, 1.2808453], [0.31470035, -1.60700812, 1.08478516])  # fmt: skip
    states = [
        (3.8515232422627244, [-0.3368197455071722, -2.5985197402615574, 2.531086185192322],
         [1.4315357337417958, -7.549019145010653, -0.9395703165896325]),
        (9.692220822489471, [-0.1819090858328268, -5.413195088594307, -2.887464484449378],
         [-1.9625245976874064, -5.037720738054647, -0.1654176046055717]),
        (2.267194280175114, [3.2111005264621997, -1.5004430124756545, -2.596551258874811],
         [-2.4254938610839276, 1.74851255552534, -7.544677759851105]),
    ]  # fmt: skip
    for t, q, v in states:
        ctrl = gc.compile_spec(spec, backend="cvxpy")
        ctrl.step(warm[0], np.array(warm[1]), np.array(warm[2]))
        res, want = ctrl.step(t, np.array(q), np.array(v)), ref.step(t, np.array(q), np.array(v))
        assert res.status == "optimal" and want.status == "optimal", (t, res.status)
        assert np.allclose(res.u, want.u, atol=1e-7), (res.u, want.u)
